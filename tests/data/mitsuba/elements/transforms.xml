<?xml version="1.0"?>
<!-- Each transform step on a rectangle, and a composition (applied first to last). -->
<scene version="3.0.0">
    <shape type="rectangle" id="translate">
        <transform name="to_world"><translate value="1 2 3"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle" id="rotate">
        <transform name="to_world"><rotate x="1" angle="90"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle" id="scale">
        <transform name="to_world"><scale x="2" y="0.5"/></transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle" id="matrix">
        <transform name="to_world">
            <matrix value="0 -1 0 4  1 0 0 5  0 0 1 6  0 0 0 1"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <shape type="rectangle" id="lookat">
        <transform name="to_world">
            <lookat origin="1, 1, 1" target="1, 1, 3" up="0, 1, 0"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
    <!-- Scale, then rotate 90 degrees about z, then translate: x -> 2 x -> 2 y -> 2 y + t. -->
    <shape type="rectangle" id="composed">
        <transform name="to_world">
            <scale x="2"/>
            <rotate z="1" angle="90"/>
            <translate x="-7"/>
        </transform>
        <bsdf type="diffuse"/>
    </shape>
</scene>
