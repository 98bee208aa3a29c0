<?xml version="1.0"?>
<!-- <default>, $name, <include>, <path>, <alias> and <ref>. -->
<scene version="3.0.0">
    <default name="albedo" value="0.25"/>
    <default name="part" value="syntax_part"/>
    <path value="include"/>
    <bsdf type="diffuse" id="gray">
        <rgb name="reflectance" value="$albedo"/>
    </bsdf>
    <alias id="gray" as="grey"/>
    <!-- syntax_part.xml is found in the folder named by <path>. -->
    <include filename="$part.xml"/>
    <shape type="rectangle" id="uses_alias">
        <ref id="grey"/>
    </shape>
</scene>
