"""Triangle meshes, BVH build (host) and traversal (jitted)."""

from mcrender.geometry.bvh import BVH, build_bvh
from mcrender.geometry.meshes import make_displaced_sphere
from mcrender.geometry.offset import offset_ray_origin
from mcrender.geometry.traverse import Hit, intersect, occluded
from mcrender.geometry.triangle import intersect_triangle

__all__ = [
    "BVH",
    "Hit",
    "build_bvh",
    "intersect",
    "intersect_triangle",
    "make_displaced_sphere",
    "occluded",
    "offset_ray_origin",
]
