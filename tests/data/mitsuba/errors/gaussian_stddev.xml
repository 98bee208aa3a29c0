<!-- error (line 5): mcrender's Gaussian filter has a standard deviation of 0.5 pixels, got 1.0 -->
<scene version="3.0.0">
    <sensor type="perspective">
        <film type="hdrfilm">
            <rfilter type="gaussian">
                <float name="stddev" value="1.0"/>
            </rfilter>
        </film>
    </sensor>
    <shape type="rectangle"/>
</scene>
