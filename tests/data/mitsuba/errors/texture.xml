<!-- error (line 5): the property 'reflectance' is a texture; mcrender reads constant values only -->
<scene version="3.0.0">
    <shape type="rectangle">
        <bsdf type="diffuse">
            <texture name="reflectance" type="bitmap">
                <string name="filename" value="wood.png"/>
            </texture>
        </bsdf>
    </shape>
</scene>
