"""Procedural triangle meshes for tests and benchmarks (host, numpy, vectorized)."""

import numpy as np


def _icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """The 12 unit vertices and 20 outward-wound faces of the regular icosahedron."""
    phi = (1.0 + 5.0**0.5) / 2.0
    v = np.array(
        [
            [-1, phi, 0],
            [1, phi, 0],
            [-1, -phi, 0],
            [1, -phi, 0],
            [0, -1, phi],
            [0, 1, phi],
            [0, -1, -phi],
            [0, 1, -phi],
            [phi, 0, -1],
            [phi, 0, 1],
            [-phi, 0, -1],
            [-phi, 0, 1],
        ],
        dtype=np.float64,
    )
    f = np.array(
        [
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ],
        dtype=np.int64,
    )
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


def geodesic_sphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    """A closed, watertight unit geodesic sphere with `20 subdivisions²` triangles.

    Each icosahedron face is split into a triangular lattice with `subdivisions`
    segments per edge and the lattice points are projected onto the sphere. A
    lattice point is identified exactly by its integer barycentric weights on the
    icosahedron vertices, so points on shared edges are merged exactly and the mesh
    is closed (every edge is shared by exactly two faces).

    **Arguments:**

    - `subdivisions`: segments per icosahedron edge, `>= 1`.

    **Returns:**

    `(vertices, faces)`: float64 `(V, 3)` and int64 `(20 subdivisions², 3)`, wound
    counterclockwise seen from outside.
    """
    n = int(subdivisions)
    if n < 1:
        raise ValueError(f"`subdivisions` must be at least 1, got {subdivisions}.")
    ico_v, ico_f = _icosahedron()
    # Lattice points (i, j) with i + j <= n; weights (n - i - j, i, j) on the face corners.
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = i + j <= n
    i, j = i[keep], j[keep]
    local = np.full((n + 1, n + 1), -1, dtype=np.int64)
    local[i, j] = np.arange(i.size)
    # Local triangles of the lattice: "up" (i,j),(i+1,j),(i,j+1) and "down" ones.
    ui, uj = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 1)
    up = np.stack([local[ui, uj], local[ui + 1, uj], local[ui, uj + 1]], axis=1)
    di, dj = np.nonzero(np.add.outer(np.arange(n), np.arange(n)) <= n - 2)
    down = np.stack([local[di + 1, dj], local[di + 1, dj + 1], local[di, dj + 1]], axis=1)
    tris = np.concatenate([up, down])  # (n², 3) in local lattice indices
    weights = np.stack([n - i - j, i, j], axis=1)  # (P, 3)
    # Per face: global key = corner ids sorted, with zero-weight corners dropped.
    corner = ico_f[:, None, :].repeat(i.size, axis=1)  # (20, P, 3)
    w = np.broadcast_to(weights, corner.shape)
    cid = np.where(w > 0, corner, 12)  # 12 sorts last and marks "unused"
    ww = np.where(w > 0, w, 0)
    order = np.argsort(cid, axis=-1, kind="stable")
    cid = np.take_along_axis(cid, order, axis=-1)
    ww = np.take_along_axis(ww, order, axis=-1)
    keys = np.concatenate([cid, ww], axis=-1).reshape(-1, 6)
    unique_keys, inverse = np.unique(keys, axis=0, return_inverse=True)
    inverse = inverse.reshape(20, i.size)
    ico_pad = np.concatenate([ico_v, np.zeros((1, 3))])
    corners = ico_pad[unique_keys[:, :3]]
    points = np.einsum("pk,pkd->pd", unique_keys[:, 3:].astype(np.float64), corners)
    vertices = points / np.linalg.norm(points, axis=1, keepdims=True)
    faces = inverse[:, tris].reshape(-1, 3)
    return vertices, faces.astype(np.int64)


def make_displaced_sphere(
    subdivisions: int = 72, amplitude: float = 0.15, frequency: float = 6.0
) -> tuple[np.ndarray, np.ndarray]:
    """A closed bumpy sphere, `20 subdivisions²` triangles (103,680 at the default 72).

    The geodesic unit sphere with every vertex `w` moved radially to
    `r(w) w`, `r(w) = 1 + amplitude · sin(f w_x) sin(f w_y) sin(f w_z)` (`f` the
    frequency). Bumps make the BVH less regular than a plain sphere's and give rays
    grazing and multiple hits. `subdivisions=224` gives about one million triangles.

    **Arguments:**

    - `subdivisions`: segments per icosahedron edge.
    - `amplitude`: relative height of the bumps, `< 1` keeps the surface star-shaped.
    - `frequency`: angular frequency `f` of the bumps.

    **Returns:**

    `(vertices, faces)`: float32 `(V, 3)` and int32 `(F, 3)`.
    """
    vertices, faces = geodesic_sphere(subdivisions)
    x, y, z = vertices.T
    radius = 1.0 + amplitude * np.sin(frequency * x) * np.sin(frequency * y) * np.sin(frequency * z)
    return (vertices * radius[:, None]).astype(np.float32), faces.astype(np.int32)
