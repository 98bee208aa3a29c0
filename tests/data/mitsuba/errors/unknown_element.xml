<!-- error (line 4): <colour> is not an element of Mitsuba's scene format -->
<scene version="3.0.0">
    <shape type="rectangle">
        <colour name="reflectance" value="0.5"/>
    </shape>
</scene>
