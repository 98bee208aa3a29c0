<!-- error (line 3): a sphere cannot be scaled non-uniformly or sheared -->
<scene version="3.0.0">
    <shape type="sphere">
        <transform name="to_world">
            <scale x="1" y="2" z="1"/>
        </transform>
    </shape>
</scene>
