<?xml version="1.0"?>
<!-- Included by ../syntax.xml; it refers to the including file's BSDF and parameter. -->
<scene version="3.0.0">
    <shape type="cube" id="included_cube">
        <ref name="bsdf" id="gray"/>
        <transform name="to_world"><scale value="$albedo"/></transform>
    </shape>
</scene>
