"""Scene files: the readers behind `mcrender.scene.load`, one module per format family.

- `mesh_files`: triangle meshes through trimesh (OBJ/MTL, PLY, STL, GLB).
- `mitsuba_xml`: Mitsuba 3 scene files (`.xml`), the supported subset mapped exactly;
  `mitsuba_document` is their syntax, `tessellation` the meshes of their built-in shapes.
- `settings`: `RenderSettings`, what a scene file says about rendering it.
"""

from mcrender.io import mesh_files, mitsuba_document, mitsuba_xml, settings, tessellation
from mcrender.io.mesh_files import SUPPORTED_FORMATS, read_mesh_file
from mcrender.io.mitsuba_document import MitsubaXMLError
from mcrender.io.mitsuba_xml import read_mitsuba_settings, read_mitsuba_xml
from mcrender.io.settings import RenderSettings

MITSUBA_FORMATS = (".xml",)
"""File suffixes `mcrender.scene.load` reads as Mitsuba scenes (`read_mitsuba_xml`)."""

__all__ = [
    "MITSUBA_FORMATS",
    "SUPPORTED_FORMATS",
    "MitsubaXMLError",
    "RenderSettings",
    "mesh_files",
    "mitsuba_document",
    "mitsuba_xml",
    "read_mesh_file",
    "read_mitsuba_settings",
    "read_mitsuba_xml",
    "settings",
    "tessellation",
]
