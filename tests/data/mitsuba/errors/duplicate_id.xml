<!-- error (line 4): the id 'paint' is already used by <bsdf type="diffuse" id="paint"> \(line 3 -->
<scene version="3.0.0">
    <bsdf type="diffuse" id="paint"/>
    <bsdf type="conductor" id="paint"/>
    <shape type="rectangle"/>
</scene>
