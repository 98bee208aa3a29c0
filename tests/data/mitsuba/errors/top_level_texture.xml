<!-- error (line 3): textures are not supported -->
<scene version="3.0.0">
    <texture type="checkerboard" id="checks"/>
    <shape type="rectangle"/>
</scene>
