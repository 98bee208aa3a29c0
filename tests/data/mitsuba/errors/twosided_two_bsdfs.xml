<!-- error (line 4): twosided needs exactly one nested BSDF .* got 2 -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="twosided">
            <bsdf type="diffuse"/>
            <bsdf type="conductor"/>
        </bsdf>
    </shape>
</scene>
