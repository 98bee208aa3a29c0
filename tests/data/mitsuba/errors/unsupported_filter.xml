<!-- error (line 5): the reconstruction filter type 'mitchell' is not supported by mcrender \(supported: box, tent, gaussian\) -->
<scene version="3.0.0">
    <sensor type="perspective">
        <film type="hdrfilm">
            <rfilter type="mitchell"/>
        </film>
    </sensor>
    <shape type="rectangle"/>
</scene>
