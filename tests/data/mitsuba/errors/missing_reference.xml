<!-- error (line 5): no object has the id 'brass' \(the ids in the scene: steel\) -->
<scene version="3.0.0">
    <bsdf type="conductor" id="steel"/>
    <shape type="rectangle">
        <ref id="brass"/>
    </shape>
</scene>
