<!-- error (line 4): the emitter type 'envmap' is not supported by mcrender \(supported: area, point, constant\) -->
<scene version="3.0.0">
    <shape type="rectangle"/>
    <emitter type="envmap">
        <string name="filename" value="sky.exr"/>
    </emitter>
</scene>
