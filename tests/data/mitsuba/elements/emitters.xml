<?xml version="1.0"?>
<!-- Point lights (by position and by to_world), a constant sky, an area light. -->
<scene version="3.0.0">
    <emitter type="point">
        <point name="position" value="1, 2, 3"/>
        <rgb name="intensity" value="10, 20, 30"/>
    </emitter>
    <emitter type="point">
        <transform name="to_world"><translate x="-4"/></transform>
    </emitter>
    <emitter type="constant">
        <rgb name="radiance" value="0.25"/>
    </emitter>
    <shape type="rectangle" id="panel">
        <emitter type="area">
            <spectrum name="radiance" value="5"/>
        </emitter>
    </shape>
</scene>
