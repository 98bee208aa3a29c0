"""Tests of mcrender.geometry: BVH build invariants, watertight traversal, offsets.

References are brute force in numpy float64 over all triangles. Every traversal
call uses `N_RAYS` rays (padded), so each (BVH, query) pair compiles once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from mcrender.geometry import (
    build_bvh,
    intersect,
    intersect_triangle,
    make_displaced_sphere,
    occluded,
    offset_ray_origin,
)
from mcrender.geometry.bvh import DENSE_TRIANGLES
from mcrender.geometry.traverse import stack_capacity
from mcrender.scenes import cornell_box

N_RAYS = 1024
POOL = 256


# ----------------------------------------------------------------------------- meshes


def _random_soup(rng, num, center, spread, size):
    centers = center + spread * rng.uniform(-1, 1, (num, 1, 3))
    tri = centers + size * rng.normal(size=(num, 3, 3))
    return tri.reshape(-1, 3), np.arange(3 * num).reshape(-1, 3)


def _icosphere():
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _subdivided_box():
    m = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    m = m.subdivide()
    return np.asarray(m.vertices), np.asarray(m.faces)


# Parts of one combined test scene, kept far apart so that rays of one part's test
# never reach another part: (vertices, faces, offset).
_OFFSETS = {"soup": (0.0, 0.0, 0.0), "sphere": (10.0, 0.0, 0.0), "box": (0.0, 10.0, 0.0)}


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(7)
    parts = {
        "soup": _random_soup(rng, 600, np.zeros(3), 1.5, 0.3),
        "sphere": _icosphere(),
        "box": _subdivided_box(),
    }
    vertices, faces, ranges = [], [], {}
    base_v, base_f = 0, 0
    for name, (v, f) in parts.items():
        vertices.append(v + np.asarray(_OFFSETS[name]))
        faces.append(f + base_v)
        ranges[name] = (base_f, base_f + len(f))
        base_v += len(v)
        base_f += len(f)
    v = np.concatenate(vertices).astype(np.float32)
    f = np.concatenate(faces).astype(np.int32)
    return {"vertices": v, "faces": f, "ranges": ranges}


@pytest.fixture(scope="module", params=[2, 4, "dense"], ids=["bvh2", "bvh4", "dense"])
def bvh(request, scene):
    # "dense": every ray tested against all ~1,000 triangles (the default only for small
    # meshes), so the traversal tests below check the dense loop over many groups too.
    if request.param == "dense":
        return build_bvh(scene["vertices"], scene["faces"], dense=True)
    return build_bvh(scene["vertices"], scene["faces"], width=request.param, dense=False)


# ------------------------------------------------------------------------ references


def _brute_force(vertices, faces, origins, directions):
    """All hits in float64 (Möller–Trumbore): `(t (n, F), b1, b2)`, `t = inf` where none."""
    v = vertices.astype(np.float64)
    p0, p1, p2 = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    o = origins.astype(np.float64)[:, None, :]
    d = directions.astype(np.float64)[:, None, :]
    pv = np.cross(d, e2[None])
    det = np.sum(e1[None] * pv, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / det
        tv = o - p0[None]
        b1 = np.sum(tv * pv, axis=-1) * inv
        qv = np.cross(tv, e1[None])
        b2 = np.sum(d * qv, axis=-1) * inv
        t = np.sum(e2[None] * qv, axis=-1) * inv
        ok = (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 0) & np.isfinite(t) & (det != 0)
    return np.where(ok, t, np.inf), b1, b2


def _pad(origins, directions):
    n = len(origins)
    assert n <= N_RAYS
    o = np.zeros((N_RAYS, 3), np.float32)
    d = np.tile(np.float32([0.0, 0.0, 1.0]), (N_RAYS, 1))
    o[:n], d[:n] = origins, directions
    return jnp.asarray(o), jnp.asarray(d), n


def _trace(bvh, origins, directions):
    o, d, n = _pad(origins, directions)
    hit = intersect(bvh, o, d, pool=POOL)
    return (np.asarray(a)[:n] for a in (hit.t, hit.prim, hit.u, hit.v))


def _occluded(bvh, origins, directions, t_max):
    o, d, n = _pad(origins, directions)
    tm = np.ones(N_RAYS, np.float32)
    tm[:n] = t_max
    return np.asarray(occluded(bvh, o, d, jnp.asarray(tm), pool=POOL))[:n]


def _unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ----------------------------------------------------------------------- correctness


def _check_against_reference(scene, bvh, origins, directions, *, t_tol=1e-4):
    v, f = scene["vertices"], scene["faces"]
    t, prim, u, w = _trace(bvh, origins, directions)
    t_all, b1_all, b2_all = _brute_force(v, f, origins, directions)
    order = np.argsort(t_all, axis=1)
    rows = np.arange(len(origins))
    t_ref = t_all[rows, order[:, 0]]
    t_second = t_all[rows, order[:, 1]]
    prim_ref = order[:, 0]
    margin = np.minimum.reduce(
        [
            b1_all[rows, prim_ref],
            b2_all[rows, prim_ref],
            1 - b1_all[rows, prim_ref] - b2_all[rows, prim_ref],
        ]
    )
    gap = np.where(np.isfinite(t_second), t_second - np.where(np.isfinite(t_ref), t_ref, 0), np.inf)
    clear = np.isfinite(t_ref) & (gap > 1e-3 * (1 + t_ref)) & (margin > 1e-4)
    # Unambiguous hits: same triangle, same t.
    np.testing.assert_array_equal(prim[clear], prim_ref[clear])
    np.testing.assert_allclose(t[clear], t_ref[clear], rtol=t_tol, atol=t_tol)
    # Every reported hit is a real one: the point o + t d lies on triangle `prim`.
    hit = prim >= 0
    p = v[f[prim[hit]]].astype(np.float64)
    from_bary = (1 - u[hit] - w[hit])[:, None] * p[:, 0] + u[hit][:, None] * p[:, 1]
    from_bary += w[hit][:, None] * p[:, 2]
    on_ray = origins[hit] + t[hit][:, None] * directions[hit]
    np.testing.assert_allclose(from_bary, on_ray, atol=1e-4 * (1 + np.abs(on_ray).max()))
    assert np.all(u[hit] >= -1e-5) and np.all(w[hit] >= -1e-5)
    assert np.all(u[hit] + w[hit] <= 1 + 1e-5)
    # No closer real hit was missed, and misses agree with the reference away from edges.
    assert np.all(t_ref[hit] >= t[hit] * (1 - t_tol) - t_tol)
    assert np.all(np.isinf(t[~hit]) & (prim[~hit] == -1))
    assert not np.any(clear & ~hit)
    return t, prim


def test_random_soup_incoherent(scene, bvh):
    rng = np.random.default_rng(1)
    n = 800
    origins = rng.uniform(-2.0, 2.0, (n, 3))
    directions = _unit(rng, n)
    t, _ = _check_against_reference(scene, bvh, origins, directions)
    assert np.mean(np.isfinite(t)) > 0.3  # the test exercises hits, not only misses


def test_axis_aligned_and_unnormalized_directions(scene, bvh):
    rng = np.random.default_rng(2)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    diagonals = np.array([[1, 1, 0], [0, -1, 1], [1, 0, -1], [-1, -1, 0]], float)
    dirs = np.concatenate([axes, diagonals])
    directions = dirs[rng.integers(0, len(dirs), 900)] * rng.uniform(0.1, 10.0, (900, 1))
    origins = rng.uniform(-2.0, 2.0, (900, 3))
    _check_against_reference(scene, bvh, origins, directions)


def test_grazing_rays(scene, bvh):
    """Rays nearly in the plane of a soup triangle, aimed through its interior."""
    rng = np.random.default_rng(3)
    lo, hi = scene["ranges"]["soup"]
    f = scene["faces"][rng.integers(lo, hi, 900)]
    p = scene["vertices"][f].astype(np.float64)
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    b = rng.dirichlet(np.ones(3), 900)
    target = np.einsum("nk,nkd->nd", b, p)
    along = p[:, 1] - p[:, 0]
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    tilt = rng.uniform(1e-3, 1e-2, (900, 1)) * rng.choice([-1, 1], (900, 1))
    directions = along + tilt * normal
    origins = target - 0.5 * directions
    _check_against_reference(scene, bvh, origins, directions)


def _closed_mesh_targets(scene, name):
    """Vertices, edge midpoints and edge points of a closed part, in float32."""
    lo, hi = scene["ranges"][name]
    f = scene["faces"][lo:hi]
    v = scene["vertices"]
    vertex_targets = v[np.unique(f)]
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    a, b = v[edges[:, 0]].astype(np.float64), v[edges[:, 1]].astype(np.float64)
    edge_targets = np.concatenate([0.5 * (a + b), 0.3 * a + 0.7 * b])
    return np.concatenate([vertex_targets, edge_targets]).astype(np.float32)


@pytest.mark.parametrize("name", ["sphere", "box"])
def test_watertight_no_leaks_through_edges_and_vertices(scene, bvh, name):
    """Rays from inside a closed mesh aimed exactly at its vertices and edges all hit."""
    rng = np.random.default_rng(4)
    center = np.asarray(_OFFSETS[name], np.float32)
    targets = _closed_mesh_targets(scene, name)
    targets = targets[rng.permutation(len(targets))]
    inside = center + rng.uniform(-0.3, 0.3, (len(targets), 3)).astype(np.float32)
    inside[: len(targets) // 4] = center  # the center: axis-aligned rays for the box
    lo, hi = scene["ranges"][name]
    for start in range(0, len(targets), N_RAYS):
        tgt = targets[start : start + N_RAYS]
        o = inside[start : start + N_RAYS]
        t, prim, _, _ = _trace(bvh, o, tgt - o)
        assert np.all(np.isfinite(t)), f"{np.sum(~np.isfinite(t))} rays leaked"
        assert np.all((prim >= lo) & (prim < hi))
        np.testing.assert_allclose(t, 1.0, atol=1e-4)  # they hit the target itself


def test_watertight_random_rays_from_inside(scene, bvh):
    rng = np.random.default_rng(5)
    n = 1000
    center = np.asarray(_OFFSETS["sphere"], np.float32)
    origins = center + rng.uniform(-0.5, 0.5, (n, 3))
    t, prim, _, _ = _trace(bvh, origins, _unit(rng, n))
    assert np.all(np.isfinite(t))


def test_occluded_agrees_with_closest_hit(scene, bvh):
    rng = np.random.default_rng(6)
    n = 1000
    origins = rng.uniform(-2.0, 2.0, (n, 3))
    directions = _unit(rng, n)
    t, _, _, _ = _trace(bvh, origins, directions)
    t_max = rng.uniform(0.0, 4.0, n)
    clear = np.abs(t - t_max) > 1e-4  # no tie between the hit and the bound
    occ = _occluded(bvh, origins, directions, t_max)
    np.testing.assert_array_equal(occ[clear], (t < t_max)[clear])
    assert 0.1 < occ.mean() < 0.9


def test_intersect_triangle_matches_reference():
    rng = np.random.default_rng(8)
    n = 2000
    p = rng.normal(size=(n, 3, 3)).astype(np.float32)
    o = rng.normal(size=(n, 3)).astype(np.float32) * 3
    target = np.einsum("nk,nkd->nd", rng.dirichlet(np.ones(3), n) * 1.2 - 0.066, p)
    d = (target - o).astype(np.float32)
    hit, t, u, v = jax.jit(intersect_triangle)(o, d, p[:, 0], p[:, 1], p[:, 2])
    t_ref, b1, b2 = _brute_force(p.reshape(-1, 3), np.arange(3 * n).reshape(-1, 3), o, d)
    t_ref, b1, b2 = (np.diagonal(a) for a in (t_ref, b1, b2))
    margin = np.minimum.reduce([b1, b2, 1 - b1 - b2])
    clear = np.abs(margin) > 1e-4
    np.testing.assert_array_equal(np.asarray(hit)[clear], np.isfinite(t_ref)[clear])
    both = clear & np.isfinite(t_ref)
    np.testing.assert_allclose(np.asarray(t)[both], t_ref[both], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(u)[both], b1[both], atol=1e-4)
    np.testing.assert_allclose(np.asarray(v)[both], b2[both], atol=1e-4)


# --------------------------------------------------------------------- BVH invariants


def _check_invariants(bvh, vertices, faces, max_leaf=4):
    lo, hi = np.asarray(bvh.node_lo), np.asarray(bvh.node_hi)
    second = np.asarray(bvh.node_second)
    start, count = np.asarray(bvh.node_start), np.asarray(bvh.node_count)
    prim_index = np.asarray(bvh.prim_index)
    num = len(faces)
    # prim_index is a permutation and the leaves' ranges partition it.
    np.testing.assert_array_equal(np.sort(prim_index), np.arange(num))
    leaf = second < 0
    assert np.all(count[leaf] >= 1) and np.all(count[leaf] <= max_leaf)
    covered = np.zeros(num, int)
    for s, c in zip(start[leaf], count[leaf], strict=True):
        covered[s : s + c] += 1
    np.testing.assert_array_equal(covered, 1)
    # Depth first: first child adjacent; children inside parents.
    interior = np.nonzero(~leaf)[0]
    for child in (interior + 1, second[interior]):
        assert np.all(child > interior) and np.all(child < len(lo))
        assert np.all(lo[child] >= lo[interior]) and np.all(hi[child] <= hi[interior])
    # Every triangle inside its leaf's box.
    tri = vertices[faces]
    leaf_of_slot = np.repeat(np.nonzero(leaf)[0], count[leaf])
    slots = np.concatenate(
        [np.arange(s, s + c) for s, c in zip(start[leaf], count[leaf], strict=True)]
    )
    t = tri[prim_index[slots]]
    assert np.all(t.min(axis=1) >= lo[leaf_of_slot]) and np.all(t.max(axis=1) <= hi[leaf_of_slot])
    # Triangle rows: the faces in prim_index order, `last` flags closing every leaf.
    data = np.asarray(bvh.tri_data)
    rot = np.asarray(bvh.tri_rot)
    f_rot = np.take_along_axis(faces[prim_index], (rot[:, None] + np.arange(3)) % 3, axis=1)
    np.testing.assert_array_equal(data[:, :9].reshape(-1, 3, 3), vertices[f_rot])
    assert np.all(f_rot[:, 0] <= f_rot[:, 1]) and np.all(f_rot[:, 0] <= f_rot[:, 2])
    last = data[:, 9] >= 2
    np.testing.assert_array_equal(np.nonzero(last)[0], np.sort(start[leaf] + count[leaf] - 1))
    # Wide tree: every leaf reached once, triangles inside every box on their path.
    box = np.asarray(bvh.wide_box)
    child = np.asarray(bvh.wide_child)
    todo = [0]
    reached = np.zeros(num, int)
    while todo:
        node = todo.pop()
        for i in range(bvh.width):
            clo, chi = box[node, :3, i], box[node, 3:, i]
            if np.any(clo > chi):
                continue  # an empty slot
            ref = child[node, i]
            if ref >= 0:
                assert ref > node  # depth first
                full = np.all(box[ref, :3] <= box[ref, 3:], axis=0)
                assert np.all(box[ref, :3][:, full] >= clo[:, None])
                assert np.all(box[ref, 3:][:, full] <= chi[:, None])
                todo.append(ref)
            else:
                first = -ref - 1
                end = first + np.argmax(last[first:]) + 1
                reached[first:end] += 1
                ids = prim_index[first:end]
                assert np.all(tri[ids].min(axis=1) >= clo) and np.all(tri[ids].max(axis=1) <= chi)
    np.testing.assert_array_equal(reached, 1)


def test_bvh_invariants(scene, bvh):
    _check_invariants(bvh, scene["vertices"], scene["faces"])


@pytest.mark.parametrize("options", [dict(split="median"), dict(max_leaf_size=1, num_bins=4)])
def test_bvh_invariants_other_builds(scene, options):
    bvh = build_bvh(scene["vertices"], scene["faces"], **options)
    _check_invariants(bvh, scene["vertices"], scene["faces"], max_leaf=_max_leaf(options))


def _max_leaf(options):
    return options.get("max_leaf_size", 4)


def test_bvh_degenerate_inputs():
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    # One triangle.
    one = build_bvh(tri, np.array([[0, 1, 2]]))
    _check_invariants(one, tri.astype(np.float32), np.array([[0, 1, 2]]))
    # Many triangles with identical centroids: the median split.
    faces = np.tile([[0, 1, 2]], (37, 1))
    same = build_bvh(tri, faces, width=2, dense=False)
    _check_invariants(same, tri.astype(np.float32), faces)
    o = np.tile([[0.2, 0.2, 1.0]], (N_RAYS, 1)).astype(np.float32)
    d = np.tile([[0.0, 0.0, -1.0]], (N_RAYS, 1)).astype(np.float32)
    for bvh in (same, build_bvh(tri, faces, dense=True)):
        hit = intersect(bvh, jnp.asarray(o), jnp.asarray(d), pool=POOL)
        assert np.all(np.asarray(hit.prim) >= 0) and np.allclose(np.asarray(hit.t), 1.0)
    assert same.depth <= 10  # balanced: median splits, not a chain


def test_small_meshes_are_traversed_densely_by_default(scene):
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert build_bvh(tri, np.tile([[0, 1, 2]], (DENSE_TRIANGLES, 1))).dense
    assert not build_bvh(tri, np.tile([[0, 1, 2]], (DENSE_TRIANGLES + 1, 1))).dense
    assert not build_bvh(tri, np.array([[0, 1, 2]]), dense=False).dense
    with pytest.raises(ValueError, match="dense"):
        build_bvh(tri, np.array([[0, 1, 2]]), dense="yes")


def test_dense_and_tree_traversal_agree_on_the_cornell_box():
    # 9,001 rays: whole dense tiles plus a padded one. The same watertight test in both,
    # so the same triangles and (in this run) bitwise the same `t`; barycentrics to
    # float rounding (the two fusions may contract multiply-adds differently).
    box = cornell_box()
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    rng = np.random.default_rng(12)
    n = 9001
    lo, hi = v.min(axis=0), v.max(axis=0)
    o = jnp.asarray(rng.uniform(lo, hi, (n, 3)), jnp.float32)
    d = jnp.asarray(_unit(rng, n), jnp.float32)
    tree, dense = build_bvh(v, f, dense=False), build_bvh(v, f, dense=True)
    a, b = intersect(tree, o, d), intersect(dense, o, d)
    assert np.mean(np.asarray(a.prim) >= 0) > 0.5
    np.testing.assert_array_equal(np.asarray(a.prim), np.asarray(b.prim))
    np.testing.assert_allclose(np.asarray(b.t), np.asarray(a.t), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(b.u), np.asarray(a.u), atol=1e-6)
    np.testing.assert_allclose(np.asarray(b.v), np.asarray(a.v), atol=1e-6)
    t_max = 0.5 * np.where(np.isfinite(np.asarray(a.t)), np.asarray(a.t), 1.0)
    t_max[::2] *= 4.0  # half the segments reach past their closest hit
    blocked = np.asarray(occluded(dense, o, d, jnp.asarray(t_max, jnp.float32)))
    expected = np.asarray(a.t) < t_max
    assert 0.2 < expected.mean() < 0.8
    np.testing.assert_array_equal(blocked, expected)


def test_large_triangles_tested_densely_ahead_of_the_walk():
    """A room around a detailed sphere: the walls are set apart and tested densely, the
    sphere walked; the same hits as the plain tree and as brute force."""
    box = cornell_box()
    sphere_v, sphere_f = make_displaced_sphere(8)
    v = np.concatenate([np.asarray(box.vertices), 0.1 * sphere_v + np.float32([0.3, 0.1, 0.3])])
    f = np.concatenate([np.asarray(box.faces), sphere_f + len(box.vertices)]).astype(np.int32)
    v = v.astype(np.float32)
    hybrid, tree = build_bvh(v, f), build_bvh(v, f, dense_large=0)
    assert hybrid.num_large == len(box.faces) and tree.num_large == 0
    _check_invariants(hybrid, v, f)
    rng = np.random.default_rng(13)
    lo, hi = v.min(axis=0), v.max(axis=0)
    o = rng.uniform(lo, hi, (N_RAYS, 3)).astype(np.float32)
    d = _unit(rng, N_RAYS).astype(np.float32)
    target = np.float32([0.3, 0.1, 0.3]) + 0.05 * rng.uniform(-1, 1, (N_RAYS // 2, 3))
    d[: N_RAYS // 2] = target - o[: N_RAYS // 2]  # half the rays aimed at the sphere
    a, b = intersect(tree, o, d, pool=POOL), intersect(hybrid, o, d, pool=POOL)
    np.testing.assert_array_equal(np.asarray(a.prim), np.asarray(b.prim))
    np.testing.assert_allclose(np.asarray(b.t), np.asarray(a.t), rtol=1e-6)
    assert np.mean(np.asarray(b.prim) >= len(box.faces)) > 0.2  # rays hit the sphere
    _check_against_reference({"vertices": v, "faces": f}, hybrid, o, d)
    t_max = 0.5 * np.where(np.isfinite(np.asarray(a.t)), np.asarray(a.t), 1.0)
    t_max[::2] *= 4.0
    blocked = np.asarray(occluded(hybrid, o, d, jnp.asarray(t_max, jnp.float32), pool=POOL))
    np.testing.assert_array_equal(blocked, np.asarray(a.t) < t_max)
    with pytest.raises(ValueError, match="dense_large"):
        build_bvh(v, f, dense_large=len(f))


@pytest.mark.parametrize(
    "vertices, faces, match",
    [
        (np.zeros((3, 3)), np.zeros((0, 3), int), "empty"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]]), "finite"),
        (np.zeros((3, 3)), np.array([[0, 1, 3]]), "index"),
        (np.zeros((3, 3)), np.array([[0, -1, 2]]), "index"),
        (np.zeros((3, 2)), np.array([[0, 1, 2]]), "shape"),
        (np.zeros((3, 3)), np.array([[0.0, 1.0, 2.0]]), "integer"),
        (np.zeros((3, 3)), np.array([[0, 1, 2]]), "split"),
        (np.array([[0.0, 0, 0], [1, 0, 0], [1e39, 1, 0]]), np.array([[0, 1, 2]]), "finite"),
    ],
)
def test_build_rejects_bad_meshes(vertices, faces, match):
    options = dict(split="middle") if match == "split" else {}
    with pytest.raises(ValueError, match=match) as info:
        build_bvh(vertices, faces, **options)
    assert str(info.value).endswith(".")  # a full sentence


def test_displaced_sphere_is_closed():
    v, f = make_displaced_sphere(6)
    assert f.shape == (20 * 36, 3)
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0


# -------------------------------------------------------------------------- offsets


@pytest.mark.parametrize("magnitude", [1.0, 1e3, 1e5])
def test_offset_prevents_self_intersection(magnitude):
    """Rays spawned on a far-away closed sphere never re-hit their own triangle."""
    rng = np.random.default_rng(9)
    v, f = make_displaced_sphere(4)
    v = v.astype(np.float64) * 0.01 * magnitude + magnitude * np.array([1.0, -0.7, 0.4])
    v = v.astype(np.float32)
    bvh = build_bvh(v, f)
    own = rng.integers(0, len(f), N_RAYS)
    p = v[f[own]].astype(np.float32)
    b = rng.dirichlet(np.ones(3), N_RAYS).astype(np.float32)
    point = (b[:, 0:1] * p[:, 0] + b[:, 1:2] * p[:, 1]) + b[:, 2:3] * p[:, 2]
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    w = _unit(rng, N_RAYS).astype(np.float32)  # both sides of the surface
    spawn = offset_ray_origin(jnp.asarray(point), jnp.asarray(normal), jnp.asarray(w))
    hit = intersect(bvh, spawn, jnp.asarray(w), pool=POOL)
    assert np.all(np.asarray(hit.prim) != own)
    # Without the offset the same rays do re-hit their triangles (the test can fail).
    raw = intersect(bvh, jnp.asarray(point), jnp.asarray(w), pool=POOL)
    assert np.any(np.asarray(raw.prim) == own)
    # The offset is small: a few thousand float32 ulps of |p| at most.
    dist = np.abs(np.asarray(spawn) - point).max(axis=1)
    assert np.all(dist <= 1e-4 * np.abs(point).sum(axis=1))


def test_offset_moves_to_the_side_of_w():
    p = jnp.asarray([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    n = jnp.asarray([[0.0, 0.0, 2.0], [0.0, 0.0, 2.0]])
    w = jnp.asarray([[0.3, 0.0, 1.0], [0.0, 0.3, -1.0]])
    out = np.asarray(offset_ray_origin(p, n, w))
    assert out[0, 2] > 3.0 and out[1, 2] < 3.0
    np.testing.assert_array_equal(out[:, :2], np.asarray(p)[:, :2])


# ------------------------------------------------------------- batching and autodiff


def test_vmap_and_fori_loop_agree_with_batch(scene):
    bvh = build_bvh(scene["vertices"], scene["faces"], width=4)
    rng = np.random.default_rng(10)
    n = 64
    o = jnp.asarray(rng.uniform(-2, 2, (n, 3)), jnp.float32)
    d = jnp.asarray(_unit(rng, n), jnp.float32)
    batch = intersect(bvh, o, d, pool=16)
    per_ray = jax.vmap(lambda oi, di: intersect(bvh, oi[None], di[None], pool=1).t[0])(o, d)
    np.testing.assert_array_equal(np.asarray(per_ray), np.asarray(batch.t))

    def body(i, acc):
        hit = intersect(bvh, o + 0.0 * i, d, pool=16)
        return acc + jnp.where(jnp.isfinite(hit.t), hit.t, 0.0)

    total = jax.jit(lambda: jax.lax.fori_loop(0, 2, body, jnp.zeros(n)))()
    np.testing.assert_allclose(np.asarray(total), 2 * np.where(np.isfinite(batch.t), batch.t, 0))


def test_vmapped_calls_route_to_the_batched_traversal(scene):
    """Nested vmaps, unbatched arguments, `occluded` and a batched BVH all match a batch."""
    bvh = build_bvh(scene["vertices"], scene["faces"], width=4)
    rng = np.random.default_rng(11)
    o = jnp.asarray(rng.uniform(-2, 2, (4, 8, 3)), jnp.float32)
    d = jnp.asarray(_unit(rng, 32).reshape(4, 8, 3), jnp.float32)
    t_max = jnp.asarray(rng.uniform(0.0, 4.0, (4, 8)), jnp.float32)
    batch = intersect(bvh, o.reshape(-1, 3), d.reshape(-1, 3), pool=16)
    nested = jax.vmap(jax.vmap(lambda oi, di: intersect(bvh, oi[None], di[None], pool=16)))(o, d)
    for name in ("t", "prim", "u", "v"):
        np.testing.assert_array_equal(
            np.asarray(getattr(nested, name)).reshape(-1), np.asarray(getattr(batch, name))
        )
    # The vmapped call is traced as one batch: the lanes' stack is (8, capacity), where
    # batching the loop itself would carry a (8, 1, capacity) stack.
    jaxpr = str(
        jax.make_jaxpr(jax.vmap(lambda oi, di: intersect(bvh, oi[None], di[None], pool=16).t))(
            o[0], d[0]
        )
    )
    capacity = stack_capacity(bvh)
    assert f"i32[8,{capacity}]" in jaxpr and f"i32[8,1,{capacity}]" not in jaxpr
    # One direction for every origin (an unbatched argument).
    shared = jax.vmap(lambda oi: intersect(bvh, oi[None], d[0, :1], pool=16).t[0])(o[0])
    single = intersect(bvh, o[0], jnp.broadcast_to(d[0, :1], (8, 3)), pool=16).t
    np.testing.assert_array_equal(np.asarray(shared), np.asarray(single))
    blocked = jax.vmap(lambda oi, di, ti: occluded(bvh, oi[None], di[None], ti[None], pool=16)[0])(
        o.reshape(-1, 3), d.reshape(-1, 3), t_max.reshape(-1)
    )
    expected = occluded(bvh, o.reshape(-1, 3), d.reshape(-1, 3), t_max.reshape(-1), pool=16)
    np.testing.assert_array_equal(np.asarray(blocked), np.asarray(expected))
    # A batched BVH (two copies) falls back to batching the loop itself.
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), bvh)
    two = jax.vmap(lambda b: intersect(b, o[0], d[0], pool=16).t)(stacked)
    np.testing.assert_array_equal(np.asarray(two), np.tile(np.asarray(batch.t[:8]), (2, 1)))


def test_gradients_do_not_flow_through_visibility(scene):
    bvh = build_bvh(scene["vertices"], scene["faces"], width=4)
    o = jnp.zeros((8, 3))
    d = jnp.tile(jnp.asarray([[1.0, 0.2, 0.1]]), (8, 1))

    def f(shift):
        hit = intersect(bvh, o + shift, d, pool=8)
        blocked = occluded(bvh, o + shift, d, 10.0, pool=8)
        return jnp.sum(jnp.where(jnp.isfinite(hit.t), hit.t, 0.0)) + jnp.sum(blocked * shift)

    g = jax.grad(f)(jnp.float32(0.1))
    assert np.isfinite(g)
