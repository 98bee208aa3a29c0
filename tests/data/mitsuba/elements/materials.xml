<?xml version="1.0"?>
<!-- Every supported BSDF on a rectangle of its own; materials are named by their ids. -->
<scene version="3.0.0">
    <bsdf type="diffuse" id="diffuse_rgb">
        <rgb name="reflectance" value="0.2, 0.4, 0.6"/>
    </bsdf>
    <bsdf type="diffuse" id="diffuse_spectrum">
        <spectrum name="reflectance" value="0.3"/>
    </bsdf>
    <bsdf type="diffuse" id="diffuse_float">
        <float name="reflectance" value="0.7"/>
    </bsdf>
    <bsdf type="diffuse" id="diffuse_default"/>
    <bsdf type="twosided" id="twosided">
        <bsdf type="diffuse">
            <rgb name="reflectance" value="0.1"/>
        </bsdf>
    </bsdf>
    <bsdf type="conductor" id="mirror"/>
    <bsdf type="conductor" id="tinted_mirror">
        <string name="material" value="none"/>
        <rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/>
    </bsdf>
    <bsdf type="twosided" id="twosided_mirror">
        <bsdf type="conductor"/>
    </bsdf>
    <bsdf type="dielectric" id="glass_default"/>
    <bsdf type="dielectric" id="water_in_air">
        <string name="int_ior" value="water"/>
        <string name="ext_ior" value="air"/>
    </bsdf>
    <bsdf type="dielectric" id="glass_in_water">
        <float name="int_ior" value="1.5"/>
        <float name="ext_ior" value="1.333"/>
    </bsdf>
    <bsdf type="phong" id="phong">
        <rgb name="diffuse_reflectance" value="0.4"/>
        <rgb name="specular_reflectance" value="0.3"/>
        <float name="exponent" value="12"/>
    </bsdf>
    <bsdf type="phong" id="phong_default"/>

    <shape type="rectangle"><ref id="diffuse_rgb"/></shape>
    <shape type="rectangle"><ref id="diffuse_spectrum"/></shape>
    <shape type="rectangle"><ref id="diffuse_float"/></shape>
    <shape type="rectangle"><ref id="diffuse_default"/></shape>
    <shape type="rectangle"><ref id="twosided"/></shape>
    <shape type="rectangle"><ref id="mirror"/></shape>
    <shape type="rectangle"><ref id="tinted_mirror"/></shape>
    <shape type="rectangle"><ref id="twosided_mirror"/></shape>
    <shape type="rectangle"><ref id="glass_default"/></shape>
    <shape type="rectangle"><ref id="water_in_air"/></shape>
    <shape type="rectangle"><ref id="glass_in_water"/></shape>
    <shape type="rectangle"><ref id="phong"/></shape>
    <shape type="rectangle"><ref id="phong_default"/></shape>
    <!-- No BSDF: Mitsuba's one-sided diffuse 0.5; with an emitter: reflectance 0. -->
    <shape type="rectangle" id="plain"/>
    <shape type="rectangle" id="lamp">
        <emitter type="area"/>
    </shape>
</scene>
