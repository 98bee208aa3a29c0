<!-- error (line 3): the shape type 'serialized' is not supported .* Convert the mesh to PLY -->
<scene version="3.0.0">
    <shape type="serialized">
        <string name="filename" value="mesh.serialized"/>
    </shape>
</scene>
