<!-- error (line 5): the parameter \$albedo has no value: define it with <default name="albedo" -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="$albedo"/>
        </bsdf>
    </shape>
</scene>
