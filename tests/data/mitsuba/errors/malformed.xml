<!-- error (line 4): is not well-formed XML: mismatched tag on line 4 -->
<scene version="3.0.0">
    <shape type="rectangle">
</scene>
