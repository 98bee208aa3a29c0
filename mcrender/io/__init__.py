"""Scene files: the readers behind `mcrender.scene.load`, one module per format family.

- `mesh_files`: triangle meshes through trimesh (OBJ/MTL, PLY, STL, GLB).
"""

from mcrender.io import mesh_files
from mcrender.io.mesh_files import SUPPORTED_FORMATS, read_mesh_file

__all__ = ["SUPPORTED_FORMATS", "mesh_files", "read_mesh_file"]
