<!-- error (line 4): a conductor with eta/k has a Fresnel reflectance .* Pass approximate_conductors=True -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="conductor">
            <rgb name="eta" value="0.2, 0.9, 1.1"/>
            <rgb name="k" value="3.9, 2.4, 2.2"/>
        </bsdf>
    </shape>
</scene>
