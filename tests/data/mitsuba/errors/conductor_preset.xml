<!-- error (line 4): the conductor preset 'Au' has a Fresnel reflectance that changes with the angle -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="conductor">
            <string name="material" value="Au"/>
        </bsdf>
    </shape>
</scene>
