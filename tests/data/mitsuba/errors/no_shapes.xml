<!-- error: has no shapes -->
<scene version="3.0.0">
    <emitter type="constant"/>
</scene>
