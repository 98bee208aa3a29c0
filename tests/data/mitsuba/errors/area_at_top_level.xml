<!-- error (line 4): an area emitter belongs inside the <shape> that emits -->
<scene version="3.0.0">
    <shape type="rectangle"/>
    <emitter type="area"/>
</scene>
