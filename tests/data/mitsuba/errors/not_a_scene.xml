<!-- error (line 2): the root element of a Mitsuba scene file must be <scene version=...>, not <shape> -->
<shape type="rectangle"/>
