<!-- error (line 2): the <scene> element has no `version` attribute -->
<scene>
    <shape type="rectangle"/>
</scene>
