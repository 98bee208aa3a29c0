"""Triangle meshes, BVH build (host) and traversal (jitted); the photon kd-tree."""

from mcrender.geometry.bvh import BVH, build_bvh
from mcrender.geometry.kdtree import (
    BallNeighbors,
    KDTree,
    Neighbors,
    build_kdtree,
    knn,
    radius_search,
)
from mcrender.geometry.meshes import make_displaced_sphere
from mcrender.geometry.offset import offset_ray_origin
from mcrender.geometry.traverse import Hit, intersect, occluded
from mcrender.geometry.triangle import intersect_triangle

__all__ = [
    "BVH",
    "BallNeighbors",
    "Hit",
    "KDTree",
    "Neighbors",
    "build_bvh",
    "build_kdtree",
    "intersect",
    "intersect_triangle",
    "knn",
    "make_displaced_sphere",
    "occluded",
    "offset_ray_origin",
    "radius_search",
]
