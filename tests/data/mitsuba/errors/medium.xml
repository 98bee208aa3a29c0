<!-- error (line 4): a <medium> is not supported inside <shape type="sphere"> -->
<scene version="3.0.0">
    <shape type="sphere">
        <medium type="homogeneous" name="interior"/>
    </shape>
</scene>
