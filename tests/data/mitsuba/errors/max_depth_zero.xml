<!-- error (line 3): max_depth must be -1 \(unbounded\) or at least 1 segment, got 0 -->
<scene version="3.0.0">
    <integrator type="path">
        <integer name="max_depth" value="0"/>
    </integrator>
    <shape type="rectangle"/>
</scene>
