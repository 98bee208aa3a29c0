<?xml version="1.0" encoding="utf-8"?>
<!-- A glass sphere and a mirror sphere in the box of box_walls.xml, written by hand for
     Mitsuba 3 and mcrender. Parameters: $spp (samples per pixel) and $res. -->
<scene version="3.0.0">
    <default name="spp" value="64"/>
    <default name="res" value="64"/>

    <integrator type="path">
        <integer name="max_depth" value="8"/>
    </integrator>

    <sensor type="perspective">
        <float name="fov" value="39.3077"/>
        <transform name="to_world">
            <lookat origin="0, 0, 3.9" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <include filename="box_walls.xml"/>

    <!-- Just below the ceiling, facing down, 1.2 x 1.2 (large: the light's images in the
         spheres, found only by BSDF sampling, stay frequent enough for a z-test). -->
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <scale value="0.6"/>
            <rotate x="1" angle="90"/>
            <translate y="0.99"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="3, 2.1, 0.7"/>
        </emitter>
    </shape>

    <!-- Glass (BK7-like 1.5 inside, Mitsuba's default air outside: eta = 1.5 / 1.000277). -->
    <shape type="sphere" id="glass_sphere">
        <point name="center" x="-0.42" y="-0.59" z="-0.1"/>
        <float name="radius" value="0.4"/>
        <bsdf type="dielectric">
            <float name="int_ior" value="1.5"/>
        </bsdf>
    </shape>
    <!-- An ideal mirror (conductor with no material preset), reflectance 0.9. -->
    <shape type="sphere" id="mirror_sphere">
        <transform name="to_world">
            <scale value="0.35"/>
            <translate x="0.45" y="-0.65" z="0.3"/>
        </transform>
        <bsdf type="conductor">
            <rgb name="specular_reflectance" value="0.9"/>
        </bsdf>
    </shape>
</scene>
