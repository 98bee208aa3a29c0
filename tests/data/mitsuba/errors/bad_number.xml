<!-- error (line 5): the value 'bright' is not a list of numbers -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="bright"/>
        </bsdf>
    </shape>
</scene>
