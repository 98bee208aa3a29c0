<!-- error (line 4): the BSDF type 'roughplastic' is not supported by mcrender \(supported: diffuse, conductor -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="roughplastic"/>
    </shape>
</scene>
