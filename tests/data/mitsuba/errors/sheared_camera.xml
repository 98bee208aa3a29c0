<!-- error (line 3): the sensor's to_world has a shear or a non-uniform scale -->
<scene version="3.0.0">
    <sensor type="perspective">
        <transform name="to_world">
            <scale x="2"/>
        </transform>
    </sensor>
    <shape type="rectangle"/>
</scene>
