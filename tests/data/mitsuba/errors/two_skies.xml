<!-- error (line 5): a scene has at most one environment emitter \(<emitter type="constant"> \(line 4 -->
<scene version="3.0.0">
    <shape type="rectangle"/>
    <emitter type="constant"/>
    <emitter type="constant"/>
</scene>
