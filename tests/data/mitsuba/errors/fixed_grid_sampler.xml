<!-- error (line 4): jitter=false places every sample at its stratum's center -->
<scene version="3.0.0">
    <sensor type="perspective">
        <sampler type="stratified">
            <boolean name="jitter" value="false"/>
        </sampler>
    </sensor>
    <shape type="rectangle"/>
</scene>
