<!-- error (line 3): principal_point_offset_x \(an off-center principal point\) is not supported -->
<scene version="3.0.0">
    <sensor type="perspective">
        <float name="principal_point_offset_x" value="0.1"/>
    </sensor>
    <shape type="rectangle"/>
</scene>
