<?xml version="1.0"?>
<!-- A perspective sensor whose parameters the tests replace with `parameters=`:
     $fov_axis, $width, $height, and a film filter $filter. -->
<scene version="3.0.0">
    <default name="fov_axis" value="x"/>
    <default name="width" value="40"/>
    <default name="height" value="30"/>
    <default name="filter" value="box"/>
    <default name="scale_x" value="1"/>
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <string name="fov_axis" value="$fov_axis"/>
        <float name="near_clip" value="0.1"/>
        <float name="far_clip" value="100"/>
        <float name="shutter_open" value="0.25"/>
        <float name="shutter_close" value="0.75"/>
        <transform name="to_world">
            <scale x="$scale_x"/>
            <lookat origin="0, 1, 5" target="0, 1, 0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="$width"/>
            <integer name="height" value="$height"/>
            <string name="file_format" value="openexr"/>
            <rfilter type="$filter"/>
        </film>
        <sampler type="stratified">
            <integer name="sample_count" value="16"/>
            <integer name="seed" value="7"/>
        </sampler>
    </sensor>
    <shape type="rectangle"/>
</scene>
