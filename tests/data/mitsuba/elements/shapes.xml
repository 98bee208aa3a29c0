<?xml version="1.0"?>
<!-- One of each shape, each with its own BSDF (so each is its own material, named by
     the shape's id), for tests/test_mitsuba_xml.py. -->
<scene version="3.0.0">
    <shape type="rectangle" id="rectangle">
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle" id="flipped_rectangle">
        <boolean name="flip_normals" value="true"/>
        <transform name="to_world">
            <translate z="5"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="cube" id="cube">
        <transform name="to_world">
            <scale x="2" y="3" z="4"/>
            <translate x="10"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="disk" id="disk">
        <transform name="to_world">
            <scale value="0.5"/>
            <translate y="-10"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="sphere" id="sphere">
        <point name="center" value="0, 20, 0"/>
        <float name="radius" value="2"/>
        <bsdf type="diffuse"/>
    </shape>
    <!-- to_world and center/radius together: to_world (translate 1 0 0) after them. -->
    <shape type="sphere" id="moved_sphere">
        <point name="center" x="0" y="0" z="-20"/>
        <float name="radius" value="0.5"/>
        <transform name="to_world">
            <translate x="1"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <!-- The OBJ has no normals: Mitsuba computes angle-weighted vertex normals. -->
    <shape type="obj" id="smooth_obj">
        <string name="filename" value="../short_block.obj"/>
        <transform name="to_world">
            <translate y="30"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="ply" id="ply">
        <string name="filename" value="../floor.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"/>
    </shape>
    <!-- A mirroring transform: the winding is reversed so the front stays the side the
         transformed normal points to. -->
    <shape type="rectangle" id="mirrored_rectangle">
        <transform name="to_world">
            <scale x="-1"/>
            <translate z="-5"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
</scene>
