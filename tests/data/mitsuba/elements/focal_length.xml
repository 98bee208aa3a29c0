<?xml version="1.0"?>
<!-- A sensor without fov (Mitsuba's default focal length, 50 mm) and no film or sampler
     (Mitsuba's defaults: 768 x 576, gaussian filter, 4 samples); no integrator. -->
<scene version="3.0.0">
    <sensor type="perspective"/>
    <shape type="rectangle"/>
</scene>
