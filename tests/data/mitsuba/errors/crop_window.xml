<!-- error (line 4): a crop window is not supported -->
<scene version="3.0.0">
    <sensor type="perspective">
        <film type="hdrfilm">
            <integer name="crop_width" value="10"/>
        </film>
    </sensor>
    <shape type="rectangle"/>
</scene>
