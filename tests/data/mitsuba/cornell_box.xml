<?xml version="1.0" encoding="utf-8"?>
<!-- A Cornell box for Mitsuba 3 and mcrender, written by hand: the walls and light of
     box_walls.xml, a tall block (a cube) and a short block (an OBJ file).
     Parameters: $spp (samples per pixel) and $res (width = height). -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="res" value="64"/>

    <integrator type="path">
        <integer name="max_depth" value="8"/>
        <integer name="rr_depth" value="5"/>
    </integrator>

    <sensor type="perspective" id="camera">
        <float name="fov" value="39.3077"/>
        <string name="fov_axis" value="x"/>
        <float name="near_clip" value="0.01"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <include filename="box_walls.xml"/>

    <!-- Just below the ceiling, facing down, 0.5 x 0.4; the default BSDF (diffuse 0.5). -->
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <scale x="0.25" y="0.2"/>
            <rotate x="1" angle="90"/>
            <translate y="0.99"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="17, 12, 4"/>
        </emitter>
    </shape>

    <shape type="cube" id="tall_block">
        <transform name="to_world">
            <scale value="0.3, 0.6, 0.3"/>
            <rotate y="1" angle="25"/>
            <translate x="-0.33" y="-0.4" z="-0.28"/>
        </transform>
        <ref id="white"/>
    </shape>
    <shape type="obj" id="short_block">
        <string name="filename" value="short_block.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <scale value="0.3"/>
            <rotate value="0, 1, 0" angle="-18"/>
            <translate value="0.33, -0.7, 0.3"/>
        </transform>
        <ref id="white"/>
    </shape>
</scene>
