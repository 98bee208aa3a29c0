<!-- error (line 5): specular_transmittance other than 1 .* is not supported -->
<scene version="3.0.0">
    <shape type="sphere">
        <bsdf type="dielectric">
            <rgb name="specular_transmittance" value="0.5"/>
        </bsdf>
    </shape>
</scene>
