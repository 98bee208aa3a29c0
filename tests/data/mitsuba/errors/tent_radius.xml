<!-- error (line 5): mcrender's tent filter has radius 1 pixel, got 2.0 -->
<scene version="3.0.0">
    <sensor type="perspective">
        <film type="hdrfilm">
            <rfilter type="tent">
                <float name="radius" value="2"/>
            </rfilter>
        </film>
    </sensor>
    <shape type="rectangle"/>
</scene>
