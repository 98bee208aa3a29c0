<!-- error (line 3): the file 'nowhere.xml' was not found -->
<scene version="3.0.0">
    <include filename="nowhere.xml"/>
</scene>
