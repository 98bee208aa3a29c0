<!-- error (line 4): diffuse_reflectance \+ specular_reflectance = \[1.1, 1.1, 1.1\] exceeds 1 -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="phong">
            <rgb name="diffuse_reflectance" value="0.6"/>
            <rgb name="specular_reflectance" value="0.5"/>
        </bsdf>
    </shape>
</scene>
