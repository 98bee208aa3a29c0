r"""Radiosity: meshing, Monte Carlo form factors against closed forms, the solvers, display.

Closed forms (Howell, "A Catalog of Radiation Heat Transfer Configuration Factors",
3rd ed., 2010; also Siegel & Howell, "Thermal Radiation Heat Transfer"):

- C-11, two parallel, directly opposed rectangles `a × b` at distance `c`, with
  `X = a/c`, `Y = b/c`:
  `F = 2/(π X Y) [ ln √((1+X²)(1+Y²)/(1+X²+Y²)) + X √(1+Y²) atan(X/√(1+Y²))
  + Y √(1+X²) atan(Y/√(1+X²)) − X atan X − Y atan Y ]` (unit squares at `c = 1`: 0.19982).
- C-14, two perpendicular rectangles with a common edge of length `l`, from the one of
  width `w` to the one of height `h`, `W = w/l`, `H = h/l`:
  `F = 1/(π W) [ W atan(1/W) + H atan(1/H) − √(H²+W²) atan(1/√(H²+W²))
  + ¼ ln{ (1+W²)(1+H²)/(1+W²+H²) · [W²(1+W²+H²)/((1+W²)(W²+H²))]^{W²}
  · [H²(1+H²+W²)/((1+H²)(H²+W²))]^{H²} } ]` (unit squares: 0.20004). A receiver
  separated from the common edge by a gap `g` follows by form-factor algebra:
  `F(H = g + h) − F(H = g)`.
- Differential area to a polygon (Lambert's contour formula, exact for the meshed
  disk): `F = (1/2π) Σ_k γ_k n · (R_k × R_{k+1}) / |R_k × R_{k+1}|`, `R_k` the vectors
  to the vertices, `γ_k` the angle between `R_k` and `R_{k+1}`; for a coaxial disk of
  radius `R` at height `h` it tends to `R²/(h² + R²)` (B-13), checked below.

The references themselves are checked first (cube closure `F_opp + 4 F_adj = 1`,
reciprocity of C-14, the polygon's disk limit), in float64 numpy.

Statistics: each Monte Carlo estimate is z-tested against its own standard error;
`|z| < 4` per test (two-sided false-alarm rate 6.3e-5); tests of many rows or group
pairs use a Šidák-corrected threshold for a family-wise rate of 1e-4. The pair
estimator is only z-tested where its kernel is bounded (no two patches sharing an
edge at an angle < 180°): there its variance is finite, while at a shared edge it is
infinite (see `form_factors`), and a z-test with the sample standard error would be
invalid. Shared edges are tested with the hemisphere estimator (a bounded Bernoulli
mean). Seeds are fixed.
"""

import importlib.util
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats as sps

from mcrender import scenes
from mcrender.bsdf import Phong
from mcrender.integrators import radiosity as rad
from mcrender.render import render
from mcrender.scene import Mesh, Scene

Z_SINGLE = 4.0  # two-sided false-alarm rate 2 (1 - Φ(4)) = 6.3e-5 per test
FAMILY_ALPHA = 1e-4


def z_family(m: int) -> float:
    """The Šidák-corrected two-sided threshold for `m` z-tests at family rate 1e-4."""
    alpha_1 = 1.0 - (1.0 - FAMILY_ALPHA) ** (1.0 / max(m, 1))
    return float(sps.norm.isf(alpha_1 / 2))


# ----------------------------------------------------------------------------------
# Closed forms (float64 numpy)
# ----------------------------------------------------------------------------------


def f_parallel(a, b, c):
    """Howell C-11: parallel, directly opposed rectangles `a × b` at distance `c`."""
    X, Y = a / c, b / c
    return (
        2.0
        / (math.pi * X * Y)
        * (
            0.5 * math.log((1 + X * X) * (1 + Y * Y) / (1 + X * X + Y * Y))
            + X * math.sqrt(1 + Y * Y) * math.atan(X / math.sqrt(1 + Y * Y))
            + Y * math.sqrt(1 + X * X) * math.atan(Y / math.sqrt(1 + X * X))
            - X * math.atan(X)
            - Y * math.atan(Y)
        )
    )


def f_perpendicular(w, h, l):  # noqa: E741
    """Howell C-14: from the `w × l` rectangle to the `h × l` one, sharing the edge `l`."""
    W, H = w / l, h / l
    s = H * H + W * W
    log_term = (
        math.log((1 + W * W) * (1 + H * H) / (1 + s))
        + W * W * math.log(W * W * (1 + s) / ((1 + W * W) * s))
        + H * H * math.log(H * H * (1 + s) / ((1 + H * H) * s))
    )
    return (
        W * math.atan(1 / W)
        + H * math.atan(1 / H)
        - math.sqrt(s) * math.atan(1 / math.sqrt(s))
        + 0.25 * log_term
    ) / (math.pi * W)


def f_point_polygon(x, n, polygon):
    """Lambert's contour formula: from a differential area at `x` (normal `n`) to a polygon."""
    R = np.asarray(polygon, np.float64) - np.asarray(x, np.float64)
    total = 0.0
    for k in range(len(R)):
        a, b = R[k], R[(k + 1) % len(R)]
        c = np.cross(a, b)
        gamma = math.atan2(np.linalg.norm(c), np.dot(a, b))
        total += gamma * np.dot(n, c) / np.linalg.norm(c)
    return abs(total) / (2.0 * math.pi)


def test_closed_forms_are_consistent():
    # A cube face sees the opposite face and four adjacent ones: they close to 1.
    assert f_parallel(1, 1, 1) + 4 * f_perpendicular(1, 1, 1) == pytest.approx(1.0, abs=1e-12)
    assert f_parallel(1, 1, 1) == pytest.approx(0.19982, abs=1e-5)  # Howell's table
    # Reciprocity A_1 F_12 = A_2 F_21 of C-14 (areas w l and h l).
    assert 0.7 * f_perpendicular(0.7, 1.9, 1.0) == pytest.approx(1.9 * f_perpendicular(1.9, 0.7, 1))
    # The polygon formula converges to the disk's R²/(h² + R²) (B-13).
    ring = [(math.cos(t), math.sin(t), 1.0) for t in np.linspace(0, 2 * math.pi, 4097)[:-1]]
    assert f_point_polygon((0, 0, 0), (0, 0, 1), ring) == pytest.approx(0.5, abs=1e-6)


# ----------------------------------------------------------------------------------
# The lab: every configuration in one mesh (one BVH, one compilation per estimator)
# ----------------------------------------------------------------------------------

EX, EY, EZ = np.eye(3)
GAP = 0.5
DISK_SEGMENTS, DISK_HEIGHT, TINY = 16, 1.0, 0.02


class Lab:
    """Triangles with a group label; configurations 10 units apart (they do not interact)."""

    def __init__(self):
        self.vertices, self.faces, self.groups = [], [], []

    def add(self, v, f, group):
        base = sum(len(x) for x in self.vertices)
        self.vertices.append(np.asarray(v, np.float64))
        self.faces.append(np.asarray(f) + base)
        self.groups += [group] * len(f)

    def rect(self, origin, e1, e2, group, m=1):
        """A rectangle `origin + s e1 + t e2` as an `m × m` grid, front side `e1 × e2`."""
        s = np.linspace(0.0, 1.0, m + 1)
        v = origin + s[:, None, None] * e1 + s[None, :, None] * e2
        idx = np.arange((m + 1) ** 2).reshape(m + 1, m + 1)
        a, b, c, d = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
        f = np.concatenate([np.stack([a, b, c], -1), np.stack([a, c, d], -1)]).reshape(-1, 3)
        self.add(v.reshape(-1, 3), f, group)

    def cube(self, center, h, inward, name, m):
        for axis in range(3):
            e = np.eye(3)
            ea, eb, ec = e[axis], e[(axis + 1) % 3], e[(axis + 2) % 3]
            for side in (1, -1):
                origin = center + h * (side * ea - eb - ec)
                e1, e2 = 2 * h * eb, 2 * h * ec
                outward_positive = side > 0
                if outward_positive == inward:
                    e1, e2 = e2, e1
                self.rect(origin, e1, e2, f"{name}{'+-'[side < 0]}{'xyz'[axis]}", m)

    def arrays(self):
        v = np.round(np.concatenate(self.vertices), 9)  # shared positions: identical floats
        return v, np.concatenate(self.faces), np.asarray(self.groups)


def build_lab():
    lab = Lab()
    o = np.zeros(3)
    # P: parallel unit squares at distance 1.
    lab.rect(o, EX, EY, "P.a")
    lab.rect(o + EZ, EY, EX, "P.b")
    # C: perpendicular unit squares with a common edge (the x axis).
    o = 10 * EX
    lab.rect(o, EX, EY, "C.a")
    lab.rect(o, EZ, EX, "C.b")
    # G: the same with the receiver lifted by a gap.
    o = 20 * EX
    lab.rect(o, EX, EY, "G.a")
    lab.rect(o + GAP * EZ, EZ, EX, "G.b")
    # D: a tiny square under a coaxial 16-gon of radius 1 at height 1 (facing down).
    o = 30 * EX
    lab.rect(o - TINY / 2 * (EX + EY), TINY * EX, TINY * EY, "D.a")
    t = 2 * math.pi * np.arange(DISK_SEGMENTS) / DISK_SEGMENTS
    ring = o + DISK_HEIGHT * EZ + np.stack([np.cos(t), np.sin(t), 0 * t], -1)
    k = np.arange(DISK_SEGMENTS)
    fan = np.stack([np.zeros_like(k), 1 + (k + 1) % DISK_SEGMENTS, 1 + k], -1)
    lab.add(np.concatenate([(o + DISK_HEIGHT * EZ)[None], ring]), fan, "D.b")
    # O: parallel squares at distance 2 with an opaque plate between them.
    o = 40 * EX
    lab.rect(o, EX, EY, "O.a")
    lab.rect(o + 2 * EZ, EY, EX, "O.b")
    lab.rect(o + EZ - 0.01 * (EX + EY), 1.02 * EX, 1.02 * EY, "O.plate")
    # E: an enclosure: a 2×2×2 box (inward, 2×2 grid per face) around a 0.8 box (outward).
    lab.cube(60 * EX, 1.0, True, "E.out", 2)
    lab.cube(60 * EX, 0.4, False, "E.in", 1)
    return lab.arrays()


SAMPLES_PER_PAIR = 512
RAYS_PER_PATCH = 8192


@pytest.fixture(scope="module")
def lab():
    """The lab's patches (one per triangle) and both estimates of F, computed once."""
    v, f, groups = build_lab()
    patches = rad.mesh_patches(v, f, albedo=0.5)
    group_of_patch = groups[np.asarray(patches.triangle)]
    key = jax.random.key(1)
    Fp, se_p = rad.form_factors(
        patches, key=key, samples_per_pair=SAMPLES_PER_PAIR, return_stderr=True
    )
    Fh = rad.form_factors(patches, key=key, method="hemisphere", rays_per_patch=RAYS_PER_PATCH)
    return dict(
        patches=patches,
        groups=group_of_patch,
        areas=np.asarray(patches.areas, np.float64),
        Fp=np.asarray(Fp, np.float64),
        se_p=np.asarray(se_p, np.float64),
        Fh=np.asarray(Fh, np.float64),
    )


def group_pairs(lab, I, J):
    """Pair estimate of `F_{I→J}` (area-weighted over `I`) and its standard error."""
    a, g = lab["areas"], lab["groups"]
    i, j = np.flatnonzero(g == I), np.flatnonzero(g == J)
    w = a[i] / a[i].sum()
    F = np.sum(w[:, None] * lab["Fp"][np.ix_(i, j)])
    var = np.sum((w[:, None] * lab["se_p"][np.ix_(i, j)]) ** 2)  # independent pairs
    return F, math.sqrt(var)


def group_hemisphere(lab, I, J):
    """Hemisphere estimate of `F_{I→J}` and its binomial standard error (plug-in)."""
    a, g = lab["areas"], lab["groups"]
    i, j = np.flatnonzero(g == I), np.flatnonzero(g == J)
    w = a[i] / a[i].sum()
    p = lab["Fh"][np.ix_(i, j)].sum(axis=1)  # each row's fraction of rays landing on J
    return np.sum(w * p), math.sqrt(np.sum(w * w * p * (1 - p) / RAYS_PER_PATCH))


REFERENCES = {
    ("P.a", "P.b"): f_parallel(1, 1, 1),
    ("C.a", "C.b"): f_perpendicular(1, 1, 1),
    ("G.a", "G.b"): f_perpendicular(1, 1 + GAP, 1) - f_perpendicular(1, GAP, 1),
}


def disk_reference():
    """F from the tiny square to the 16-gon: the contour formula averaged over the square."""
    nodes = (np.arange(8) + 0.5) / 8 - 0.5  # midpoint rule; F varies by ~1e-4 over it
    t = 2 * math.pi * np.arange(DISK_SEGMENTS) / DISK_SEGMENTS
    ring = np.stack([np.cos(t), np.sin(t), np.full_like(t, DISK_HEIGHT)], -1)
    values = [
        f_point_polygon((TINY * x, TINY * y, 0), (0, 0, 1), ring) for x in nodes for y in nodes
    ]
    return float(np.mean(values))


REFERENCES[("D.a", "D.b")] = disk_reference()


# Every configuration with both estimators, except the pair estimator at the shared edge
# (C): its variance is infinite there, so a z-test would be invalid (module docstring).
CLOSED_FORM_CASES = [
    (method, pair)
    for method in ("pairs", "hemisphere")
    for pair in REFERENCES
    if not (method == "pairs" and pair[0] == "C.a")
]


@pytest.mark.parametrize(
    "method, pair", CLOSED_FORM_CASES, ids=[f"{m}-{p[0][0]}" for m, p in CLOSED_FORM_CASES]
)
def test_form_factor_closed_forms(lab, method, pair):
    estimate = group_pairs if method == "pairs" else group_hemisphere
    F, se = estimate(lab, *pair)
    z = (F - REFERENCES[pair]) / se
    assert abs(z) < Z_SINGLE, (F, REFERENCES[pair], se)
    if method == "pairs" or pair[0] == "D.a":
        return  # pairs: reciprocal by construction; D: too few rays reach the tiny square
    # The reverse direction, through reciprocity of the references: A_a F_ab = A_b F_ba.
    a, g = lab["areas"], lab["groups"]
    ratio = a[g == pair[0]].sum() / a[g == pair[1]].sum()
    F_back, se_back = estimate(lab, pair[1], pair[0])
    assert abs(F_back - ratio * REFERENCES[pair]) < Z_SINGLE * se_back


def test_occluded_pairs_are_exactly_zero(lab):
    g = lab["groups"]
    block = np.ix_(g == "O.a", g == "O.b")
    assert np.all(lab["Fp"][block] == 0) and np.all(lab["Fh"][block] == 0)
    # Without the plate they would see each other (F = 0.0683 for unit squares at 2).
    assert f_parallel(1, 1, 2) > 0.06


def test_enclosure_rows_sum_to_one(lab):
    g, Fp, se = lab["groups"], lab["Fp"], lab["se_p"]
    inside = np.char.startswith(g.astype(str), "E.")
    # Hemisphere: every ray from inside the closed box hits the front of some patch once,
    # so a row is (rays that found a patch) / rays. In float32 about one ray in a million is
    # lost (a point sampled on an edge shared with a perpendicular wall escapes through
    # it; a ray through a shared edge whose tie picks the neighbor's back face), so allow
    # at most 2 lost rays per row and 1e-5 of them in all (none is lost at this seed).
    lost = np.rint((1.0 - lab["Fh"][inside].sum(axis=1)) * RAYS_PER_PATCH)
    assert np.all(lost >= 0) and np.all(lost <= 2), lost
    assert lost.sum() <= 1e-5 * inside.sum() * RAYS_PER_PATCH
    # Pairs: the inner box's patches see only the outer box, at distance >= 0.6 (a bounded
    # kernel); their rows sum to 1 within their standard errors (independent entries).
    inner = np.flatnonzero(np.char.startswith(g.astype(str), "E.in"))
    z = (Fp[inner].sum(axis=1) - 1.0) / np.sqrt((se[inner] ** 2).sum(axis=1))
    assert np.max(np.abs(z)) < z_family(inner.size), z


def test_reciprocity(lab):
    a, g = lab["areas"], lab["groups"]
    # Pairs: symmetrized (each unordered pair estimated once), exact up to float32 rounding.
    flux = a[:, None] * lab["Fp"]
    np.testing.assert_allclose(flux, flux.T, rtol=1e-5, atol=1e-12)
    # Hemisphere: rows are independent estimates; A_I F_IJ = A_J F_JI per face of the
    # enclosure, within the binomial errors of the two directions.
    faces = sorted({x for x in g if x.startswith("E.")})
    zs = []
    for n, I in enumerate(faces):
        for J in faces[n + 1 :]:
            (f_ij, s_ij), (f_ji, s_ji) = group_hemisphere(lab, I, J), group_hemisphere(lab, J, I)
            A_I, A_J = a[g == I].sum(), a[g == J].sum()
            se = math.hypot(A_I * s_ij, A_J * s_ji)
            if se > 0:
                zs.append((A_I * f_ij - A_J * f_ji) / se)
    assert len(zs) > 40
    assert np.max(np.abs(zs)) < z_family(len(zs)), zs


def test_pairs_and_hemisphere_agree_with_occlusion(lab):
    # Face to face in the enclosure where the pair kernel is bounded: opposite outer faces
    # (half hidden from each other by the inner box) and inner <-> outer faces.
    g = lab["groups"]
    faces = sorted({x for x in g if x.startswith("E.")})
    zs, hidden = [], 0
    for I in faces:
        for J in faces:
            adjacent_outer = I.startswith("E.out") and J.startswith("E.out") and I[-1] != J[-1]
            if I == J or adjacent_outer or (I.startswith("E.in") and J.startswith("E.in")):
                continue
            (fp, sp), (fh, sh) = group_pairs(lab, I, J), group_hemisphere(lab, I, J)
            if sp == 0 and sh == 0:  # out of sight (inner +x and outer -x): both exactly 0
                assert fp == 0 and fh == 0, (I, J)
                hidden += 1
                continue
            zs.append((fp - fh) / math.hypot(sp, sh))
    assert hidden == 12 and len(zs) == 6 + 72 - 12
    assert np.max(np.abs(zs)) < z_family(len(zs)), zs


# ----------------------------------------------------------------------------------
# Meshing
# ----------------------------------------------------------------------------------


def test_meshing_subdivides_to_target_and_locates_points():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [3, 0, 1], [3, 0, 5], [3, 0.2, 1]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    albedo = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]])
    patches = rad.mesh_patches(
        v, f, albedo, emission=np.array([[1, 1, 1], [0, 0, 0]]), max_edge=0.3
    )
    c = np.asarray(patches.corners, np.float64)
    edges = np.linalg.norm(c[:, [1, 2, 0]] - c, axis=-1).max(axis=1)
    tri = np.asarray(patches.triangle)
    longest = np.array([math.sqrt(2), math.sqrt(16 + 0.04)])
    levels = np.ceil(np.log2(longest / 0.3)).astype(int)  # the fewest halvings below 0.3
    assert np.all(edges <= 0.3 + 1e-6)
    assert np.all(longest / 2 ** (levels - 1) > 0.3)
    np.testing.assert_array_equal(np.bincount(tri), 4**levels)
    source_area = 0.5 * np.linalg.norm(
        np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1
    )
    np.testing.assert_allclose(np.bincount(tri, np.asarray(patches.areas)), source_area, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(patches.albedo), albedo[tri], rtol=1e-6)
    assert np.all(np.asarray(patches.emission)[tri == 1] == 0)
    # Patch winding and normal agree with the source triangle.
    n = np.cross(c[:, 1] - c[:, 0], c[:, 2] - c[:, 0])
    assert np.all(np.einsum("ij,ij->i", n, np.asarray(patches.normals)) > 0)

    # `locate` finds the patch holding a point, and its barycentrics in that patch.
    gen = np.random.default_rng(3)
    t = gen.integers(0, 2, 4000)
    b = gen.random((4000, 2))
    b = np.where(b.sum(1, keepdims=True) > 1, 1 - b, b)
    patch, w = patches.locate(jnp.asarray(t), jnp.asarray(b, jnp.float32))
    patch, w = np.asarray(patch), np.asarray(w, np.float64)
    p = v[f[t, 0]] * (1 - b.sum(1, keepdims=True)) + v[f[t, 1]] * b[:, :1] + v[f[t, 2]] * b[:, 1:]
    assert np.all(tri[patch] == t)
    assert np.all(w >= 0) and np.allclose(w.sum(1), 1, atol=1e-5)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", w, c[patch]), p, atol=2e-6)


def test_interpolation_weights_split_at_creases():
    # Two coplanar triangles and a third at 90° sharing an edge.
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [1, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    patches = rad.mesh_patches(v, f, 0.5, max_edge=0.8)
    weights = np.asarray(patches.smooth_weight)
    np.testing.assert_allclose(weights.sum(-1), 1.0, rtol=1e-6)
    radiance = jnp.asarray(
        np.where(np.asarray(patches.triangle)[:, None] == 2, 5.0, 1.0) * np.ones(3)
    )
    corner = np.asarray(patches.corner_radiance(radiance))
    # The floor's corners never take the wall's value, however they are welded.
    floor = np.asarray(patches.triangle) < 2
    np.testing.assert_allclose(corner[floor], 1.0, rtol=1e-6)
    np.testing.assert_allclose(corner[~floor], 5.0, rtol=1e-6)


def test_rejects_non_diffuse_materials():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    scene = Scene.from_meshes(
        [Mesh(v, [[0, 1, 2]], material=Phong(0.3, 0.3, 20.0), name="shiny_floor")],
        name="test scene",
    )
    with pytest.raises(ValueError, match="shiny_floor.*Phong"):
        rad.mesh_scene(scene)
    with pytest.raises(ValueError, match="method"):
        rad.form_factors(rad.mesh_patches(v, [[0, 1, 2]], 0.5), key=jax.random.key(0), method="x")


# ----------------------------------------------------------------------------------
# Solving: the white furnace, relighting, iterative methods
# ----------------------------------------------------------------------------------

RHO = np.array([0.3, 0.5, 0.8])
LE = np.array([1.0, 2.0, 3.0])


@pytest.fixture(scope="module")
def furnace():
    """`furnace_box` (albedo ρ, emission L_e) in 48 patches; hemisphere F (rows exactly 1)."""
    scene = scenes.furnace_box(albedo=RHO, emission=LE, resolution=(16, 16))
    patches = rad.mesh_scene(scene, max_edge=2.0)
    F = rad.form_factors(patches, key=jax.random.key(2), method="hemisphere", rays_per_patch=256)
    return scene, patches, F


ITERATIONS = {"direct": 1, "jacobi": 200, "gauss_seidel": 120, "shooting": 48 * 150}


@pytest.mark.parametrize("method", list(ITERATIONS))
def test_white_furnace(furnace, method):
    _, patches, F = furnace
    assert patches.num_patches == 48
    # Rows of a closed box sum to 1: no ray is lost at this key (about one in a million
    # can be in float32, see test_enclosure_rows_sum_to_one; it would show here first).
    np.testing.assert_allclose(np.asarray(F).sum(axis=1), 1.0, atol=1e-6)
    sol = rad.solve(
        F,
        patches.albedo,
        patches.emission,
        method=method,
        iterations=ITERATIONS[method],
        areas=patches.areas,
    )
    expected = LE / (1 - RHO)  # L = L_e + ρ L on every patch
    np.testing.assert_allclose(
        np.asarray(sol.radiance), np.broadcast_to(expected, (48, 3)), rtol=2e-5
    )
    # Relighting with a new L_e equals a fresh solve (direct: from the kept LU factors).
    new = jax.random.uniform(jax.random.key(5), (48, 3)) * 4.0
    relit = sol.relight(new)
    fresh = rad.solve(
        F, patches.albedo, new, method=method, iterations=ITERATIONS[method], areas=patches.areas
    )
    np.testing.assert_allclose(
        np.asarray(relit.radiance), np.asarray(fresh.radiance), rtol=1e-5, atol=1e-5
    )
    if method == "direct":
        assert sol.lu is not None and sol.history is None
    else:
        h = np.asarray(sol.history)
        assert h.shape == (ITERATIONS[method] + 1,)
        assert h[-1] < 1e-5 * h[0]


@pytest.fixture(scope="module")
def general_system(lab):
    """A system without a closed form: the lab's enclosure, random ρ and sparse L_e.

    The enclosure's block of the hemisphere estimate of `F` (closed: rows sum to 1).
    """
    inside = np.flatnonzero(np.char.startswith(lab["groups"].astype(str), "E."))
    F = jnp.asarray(lab["Fh"][np.ix_(inside, inside)], jnp.float32)
    gen = np.random.default_rng(7)
    albedo = jnp.asarray(gen.uniform(0.2, 0.9, (inside.size, 3)), jnp.float32)
    lit = gen.random((inside.size, 1)) < 0.2
    emission = jnp.asarray(gen.uniform(0, 1, (inside.size, 3)) * lit, jnp.float32)
    areas = jnp.asarray(lab["areas"][inside], jnp.float32)
    return F, albedo, emission, areas, rad.solve(F, albedo, emission)


@pytest.mark.parametrize(
    "method, iterations", [("jacobi", 300), ("gauss_seidel", 150), ("shooting", 60 * 200)]
)
def test_iterative_methods_converge_to_the_direct_solution(general_system, method, iterations):
    F, albedo, emission, areas, direct = general_system
    sol = rad.solve(F, albedo, emission, method=method, iterations=iterations, areas=areas)
    np.testing.assert_allclose(
        np.asarray(sol.radiance), np.asarray(direct.radiance), rtol=1e-4, atol=1e-6
    )
    h = np.asarray(sol.history)
    assert float(rad.residual_norm(F, albedo, emission, sol.radiance)) < 1e-5 * h[0]
    assert h[0] == pytest.approx(float(jnp.linalg.norm(emission)), rel=1e-6)  # L^(0) = 0
    # Stopping at a tolerance freezes the iterate at the first iteration below it.
    frozen = rad.solve(
        F, albedo, emission, method=method, iterations=iterations, tol=1e-3, areas=areas
    )
    k = frozen.iterations_to_tol
    hf = np.asarray(frozen.history)
    assert k is not None and 0 < k < iterations
    assert hf[k] <= 1e-3 * hf[0] < hf[k - 1]
    assert np.all(hf[k:] == hf[k])


def test_solve_is_differentiable(furnace):
    # d/dρ of Σ_i L_i for a uniform ρ is N L_e / (1 - ρ)² per channel: the gradient with
    # respect to the per-patch albedo, summed over patches, must give that.
    _, patches, F = furnace
    grad = jax.grad(lambda r: jnp.sum(rad.solve(F, r, patches.emission).radiance))(patches.albedo)
    np.testing.assert_allclose(np.asarray(grad).sum(0), 48 * LE / (1 - RHO) ** 2, rtol=1e-3)


# ----------------------------------------------------------------------------------
# Display
# ----------------------------------------------------------------------------------


def test_render_furnace(furnace):
    scene, patches, F = furnace
    sol = rad.solve(F, patches.albedo, patches.emission)
    expected = LE / (1 - RHO)
    for interpolate in (False, True):  # a traced flag: one compiled render for both
        integrator = rad.RadiosityIntegrator(patches, sol, interpolate=interpolate)
        result = render(scene, integrator, spp=2, key=jax.random.key(4))
        assert result.image.shape == (16, 16, 3)
        assert np.all(np.isfinite(result.image)) and np.all(result.image >= 0)
        np.testing.assert_allclose(result.image, np.broadcast_to(expected, (16, 16, 3)), rtol=1e-4)


# ----------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------


def run_experiment(out):
    path = pathlib.Path(__file__).parent.parent / "experiments" / "radiosity.py"
    spec = importlib.util.spec_from_file_location("radiosity_experiment", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main(["--quick", "--out", str(out)])


def test_experiment_quick(tmp_path):
    import csv

    summary = run_experiment(tmp_path)
    for name in ("radiosity_images.png", "radiosity_convergence.png", "radiosity_scaling.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    with open(tmp_path / "radiosity.csv") as f:
        rows = list(csv.DictReader(f))
    assert {r["method"] for r in rows} == {
        "direct",
        "relight",
        "jacobi",
        "gauss_seidel",
        "shooting",
    }
    assert {r["form_factors"] for r in rows} == {"hemisphere", "pairs"}
    assert summary["relight_error"] < 1e-4
    # A hemisphere row is a fraction of rays: at most 1 (the box is open at the front).
    assert summary["row_sum_max"]["hemisphere"] <= 1 + 1e-6
    for name, img in summary["images"].items():
        assert np.all(np.isfinite(img)) and np.all(img >= 0), name
        assert img.mean() > 0.01, name
    with open(tmp_path / "radiosity_scaling.csv") as f:
        scaling = list(csv.DictReader(f))
    # The N² cost, checked where it is exact rather than on noisy shared-machine timings
    # (tests never assert on time): F holds exactly 4 N² bytes, the pair estimator traces
    # exactly N(N-1)/2 pairs, and the LU factors take 3 · 4 N² bytes.
    n = np.array([int(r["patches"]) for r in scaling])
    assert len(n) >= 3 and np.all(np.diff(n) > 0)
    np.testing.assert_array_equal([int(r["F_bytes"]) for r in scaling], 4 * n**2)
    np.testing.assert_array_equal([int(r["pairs"]) for r in scaling], n * (n - 1) // 2)
    np.testing.assert_array_equal([int(r["lu_bytes"]) for r in scaling], 12 * n**2)
    assert all(float(r["ff_pairs_seconds"]) > 0 for r in scaling)
