<!-- error (line 3): the shape type 'cylinder' is not supported by mcrender \(supported: obj, ply, rectangle, cube, disk, sphere\) -->
<scene version="3.0.0">
    <shape type="cylinder"/>
</scene>
