<!-- error (line 3): the sensor type 'orthographic' is not supported by mcrender \(supported: perspective, thinlens\) -->
<scene version="3.0.0">
    <sensor type="orthographic"/>
    <shape type="rectangle"/>
</scene>
