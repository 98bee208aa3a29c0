<!-- error (line 5): spectra given per wavelength are not supported -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <spectrum name="reflectance" value="400:0.1, 700:0.9"/>
        </bsdf>
    </shape>
</scene>
