<!-- error (line 3): the include is recursive \(recursive_include.xml -> recursive_include.xml\) -->
<scene version="3.0.0">
    <include filename="recursive_include.xml"/>
</scene>
