<!-- error (line 3): the integrator type 'volpath' is not supported by mcrender \(supported: path\)\. Pick mcrender's integrator -->
<scene version="3.0.0">
    <integrator type="volpath"/>
    <shape type="rectangle"/>
</scene>
