<!-- error (line 5): <bsdf type="diffuse"> \(line 4 of .*\) has the property 'roughness', which mcrender does not read -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <float name="roughness" value="0.3"/>
        </bsdf>
    </shape>
</scene>
