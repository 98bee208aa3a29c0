<!-- error (line 5): a dielectric cannot be two-sided -->
<scene version="3.0.0">
    <shape type="sphere">
        <bsdf type="twosided">
            <bsdf type="dielectric"/>
        </bsdf>
    </shape>
</scene>
