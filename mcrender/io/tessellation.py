"""Triangle meshes of Mitsuba's built-in shapes, in their object space.

mcrender traces triangles only, so the shapes a Mitsuba scene declares without a file
become meshes here (each `(vertices, faces, normals or None)`, counterclockwise seen
from the front, which is the side the shape's normal points to):

- `rectangle()`: `[-1, 1]^2` in the plane `z = 0`, normal `+z`: two triangles, exact.
- `cube()`: `[-1, 1]^3`, normals outwards: twelve triangles, exact (flat shaded).
- `disk(segments)`: the unit disk in `z = 0`, normal `+z`, as a fan of `segments`
  triangles around the center. The ring's radius is chosen so that the polygon has
  the disk's area `pi` (`r^2 = 2 pi / (n sin(2 pi / n))`: r = 1.0002 for 128 segments): a
  disk light keeps its power. Its outline lies within `2e-4` (relative) of the circle
  for 128 segments.
- `sphere(subdivisions)`: the unit sphere as an icosphere (the icosahedron with each
  triangle split into four `subdivisions` times: `20 * 4^k` triangles, 5,120 for
  `k = 4`), scaled so that its area is the sphere's `4 pi` (a sphere light keeps its
  power, and so does the mean projected area). Its vertices carry the exact sphere
  normals as shading normals. The surface lies within 0.06 % of the radius of the
  sphere for `k = 4` (0.24 % for 3, 0.015 % for 5).

`angle_weighted_normals` gives the vertex normals of a mesh file without any, the way
Mitsuba computes them (each face's unit normal weighted by its angle at the vertex;
Thürmer & Wüthrich 1998).
"""

import math

import numpy as np

__all__ = ["angle_weighted_normals", "cube", "disk", "rectangle", "sphere"]


def rectangle() -> tuple[np.ndarray, np.ndarray, None]:
    """`[-1, 1]^2 x {0}`, normal `+z`: 4 vertices, 2 triangles, flat."""
    v = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]]), None


def cube() -> tuple[np.ndarray, np.ndarray, None]:
    """`[-1, 1]^3` with outward normals: 24 vertices (4 per face), 12 triangles, flat."""
    vertices, faces = [], []
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3  # (a, b, axis) is a right-handed frame
        for side in (-1.0, 1.0):
            corners = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            if side < 0:
                corners = corners[::-1]  # counterclockwise seen from outside
            first = len(vertices)
            for u, w in corners:
                p = np.zeros(3)
                p[axis], p[a], p[b] = side, u, w
                vertices.append(p)
            faces += [[first, first + 1, first + 2], [first, first + 2, first + 3]]
    return np.array(vertices), np.array(faces), None


def disk(segments: int) -> tuple[np.ndarray, np.ndarray, None]:
    """The unit disk in `z = 0`, normal `+z`, as `segments` triangles of the disk's area."""
    if not isinstance(segments, int) or isinstance(segments, bool) or segments < 3:
        raise ValueError(f"`disk_segments` must be an int >= 3, got {segments!r}.")
    angle = 2.0 * np.pi * np.arange(segments) / segments
    radius = math.sqrt(2.0 * math.pi / (segments * math.sin(2.0 * math.pi / segments)))
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(segments)], 1)
    v = np.concatenate([np.zeros((1, 3)), ring])
    k = np.arange(segments)
    f = np.stack([np.zeros(segments, np.int64), 1 + k, 1 + (k + 1) % segments], axis=1)
    return v, f, None


def sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The unit sphere as an icosphere of the sphere's area, with exact vertex normals."""
    import trimesh

    if not isinstance(subdivisions, int) or isinstance(subdivisions, bool) or subdivisions < 0:
        raise ValueError(f"`sphere_subdivisions` must be an int >= 0, got {subdivisions!r}.")
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    v = np.asarray(mesh.vertices, np.float64)
    f = np.asarray(mesh.faces, np.int64)
    normals = v / np.linalg.norm(v, axis=1, keepdims=True)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    area = 0.5 * float(np.sum(np.linalg.norm(cross, axis=1)))
    return normals * math.sqrt(4.0 * math.pi / area), f, normals


def angle_weighted_normals(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unit vertex normals: the sum of each incident face's unit normal times its angle there.

    Vertices on no (non-degenerate) face get a zero normal (`assemble` falls back to
    the face normal for them).
    """
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    length = np.linalg.norm(cross, axis=1, keepdims=True)
    unit = np.where(length > 0, cross / np.where(length > 0, length, 1.0), 0.0)
    normals = np.zeros_like(v, dtype=np.float64)
    for k in range(3):
        e1 = v[f[:, (k + 1) % 3]] - v[f[:, k]]
        e2 = v[f[:, (k + 2) % 3]] - v[f[:, k]]
        cos = np.einsum("ij,ij->i", e1, e2) / np.maximum(
            np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1), 1e-300
        )
        np.add.at(normals, f[:, k], unit * np.arccos(np.clip(cos, -1.0, 1.0))[:, None])
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
