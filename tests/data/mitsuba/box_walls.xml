<?xml version="1.0" encoding="utf-8"?>
<!-- The walls of a box [-1, 1]^3, open towards +z (the camera), and their BSDFs.
     Included by cornell_box.xml and glass_mirror_box.xml. Written by hand for mcrender's
     tests and benchmarks/validate_mitsuba.py. -->
<scene version="3.0.0">
    <bsdf type="diffuse" id="white">
        <rgb name="reflectance" value="0.725, 0.71, 0.68"/>
    </bsdf>
    <bsdf type="twosided" id="red">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.63, 0.065, 0.05"/>
        </bsdf>
    </bsdf>
    <bsdf type="twosided" id="green">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.14 0.45 0.091"/>
        </bsdf>
    </bsdf>

    <!-- y = -1, facing up: a PLY file without normals. -->
    <shape type="ply" id="floor">
        <string name="filename" value="floor.ply"/>
        <ref id="white"/>
    </shape>
    <!-- y = +1, facing down. -->
    <shape type="rectangle" id="ceiling">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <translate y="1"/>
        </transform>
        <ref name="bsdf" id="white"/>
    </shape>
    <!-- z = -1, facing the camera. -->
    <shape type="rectangle" id="back_wall">
        <transform name="to_world">
            <translate value="0, 0, -1"/>
        </transform>
        <ref id="white"/>
    </shape>
    <!-- x = -1, facing +x. -->
    <shape type="rectangle" id="left_wall">
        <transform name="to_world">
            <rotate y="1" angle="90"/>
            <translate x="-1"/>
        </transform>
        <ref id="red"/>
    </shape>
    <!-- x = +1, facing -x: a 3x3 matrix (a rotation by -90 degrees about y), then a shift. -->
    <shape type="rectangle" id="right_wall">
        <transform name="to_world">
            <matrix value="0 0 -1  0 1 0  1 0 0"/>
            <translate x="1"/>
        </transform>
        <ref id="green"/>
    </shape>
</scene>
