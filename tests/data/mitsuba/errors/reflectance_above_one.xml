<!-- error (line 5): the reflectance 'reflectance' \[1.5, 0.2, 0.2\] lies outside \[0, 1\] -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="1.5, 0.2, 0.2"/>
        </bsdf>
    </shape>
</scene>
