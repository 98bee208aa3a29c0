<!-- error (line 5): unknown medium 'glass' for int_ior; Mitsuba's named media are -->
<scene version="3.0.0">
    <shape type="sphere">
        <bsdf type="dielectric">
            <string name="int_ior" value="glass"/>
        </bsdf>
    </shape>
</scene>
