<!-- error (line 6): the property 'reflectance' is given twice -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.5"/>
            <rgb name="reflectance" value="0.6"/>
        </bsdf>
    </shape>
</scene>
