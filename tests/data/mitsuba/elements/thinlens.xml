<?xml version="1.0"?>
<scene version="3.0.0">
    <integrator type="path"/>
    <sensor type="thinlens">
        <float name="aperture_radius" value="0.1"/>
        <float name="focus_distance" value="4"/>
        <string name="focal_length" value="35mm"/>
        <transform name="to_world">
            <lookat origin="0, 0, 4" target="0, 0, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="16"/>
            <integer name="height" value="16"/>
            <rfilter type="tent"/>
            <boolean name="sample_border" value="true"/>
        </film>
    </sensor>
    <shape type="rectangle"/>
</scene>
