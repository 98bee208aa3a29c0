<!-- error (line 5): <srgb> is not supported; give linear RGB with <rgb> -->
<scene version="0.6.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <srgb name="reflectance" value="#808080"/>
        </bsdf>
    </shape>
</scene>
