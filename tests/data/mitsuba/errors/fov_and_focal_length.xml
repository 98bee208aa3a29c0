<!-- error (line 3): give either fov or focal_length, not both -->
<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <string name="focal_length" value="35mm"/>
    </sensor>
    <shape type="rectangle"/>
</scene>
