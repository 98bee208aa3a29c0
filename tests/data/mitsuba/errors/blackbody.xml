<!-- error (line 5): spectra from files or plugins \(e.g. blackbody\) are not supported -->
<scene version="3.0.0">
    <shape type="rectangle">
        <emitter type="area">
            <spectrum name="radiance" type="blackbody">
                <float name="temperature" value="5000"/>
            </spectrum>
        </emitter>
    </shape>
</scene>
