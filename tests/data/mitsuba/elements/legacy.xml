<?xml version="1.0"?>
<!-- A Mitsuba 0.6 file: camelCase names, upgraded as Mitsuba 3 upgrades them. -->
<scene version="0.6.0">
    <integrator type="path">
        <integer name="maxDepth" value="5"/>
        <integer name="rrDepth" value="2"/>
    </integrator>
    <sensor type="perspective">
        <float name="fov" value="30"/>
        <string name="fovAxis" value="y"/>
        <transform name="toWorld">
            <lookat origin="0, 0, 5" target="0, 0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="ldsampler">
            <integer name="sampleCount" value="32"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="20"/>
            <integer name="height" value="10"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="sphere">
        <float name="radius" value="0.5"/>
        <bsdf type="dielectric">
            <float name="intIOR" value="1.6"/>
            <float name="extIOR" value="1.0"/>
        </bsdf>
    </shape>
    <shape type="rectangle" id="floor">
        <transform name="toWorld">
            <rotate x="1" angle="-90"/>
            <translate y="-0.5"/>
        </transform>
        <bsdf type="phong">
            <rgb name="diffuseReflectance" value="0.5"/>
            <rgb name="specularReflectance" value="0.25"/>
            <float name="exponent" value="40"/>
        </bsdf>
    </shape>
</scene>
