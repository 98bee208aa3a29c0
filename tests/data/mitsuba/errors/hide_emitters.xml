<!-- error (line 3): hide_emitters=true is not supported -->
<scene version="3.0.0">
    <integrator type="path">
        <boolean name="hide_emitters" value="true"/>
    </integrator>
    <shape type="rectangle"/>
</scene>
