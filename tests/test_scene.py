"""Tests of mcrender.scene, mcrender.emitters and mcrender.scenes.

Loading (OBJ+MTL, PLY, STL, GLB written to tmp_path), validation errors, the
material table's dispatch, ray queries against a brute-force reference, the Cornell
box's published geometry, and the light sampler's pdfs (a z-test of the solid angle
of triangle lights against the Van Oosterom-Strackee closed form).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from scipy import stats

from mcrender import scenes
from mcrender.bsdf import Lambert, Mirror, Phong
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, PointLights
from mcrender.scene import MaterialTable, Mesh, Scene, SceneError, SurfaceInteraction, load

# ----------------------------------------------------------------------------------
# Shared jitted queries (compiled once per scene structure) and references
# ----------------------------------------------------------------------------------

_intersect = jax.jit(lambda scene, o, d, t: scene.intersect(o, d, t))
_occluded = jax.jit(lambda scene, o, d, t_max, t: scene.occluded(o, d, t_max, t))
_sample_li = jax.jit(jax.vmap(lambda scene, u, p: scene.sample_li(u, p), in_axes=(None, 0, None)))
_pdf_li = jax.jit(jax.vmap(lambda scene, p, si: scene.pdf_li(p, si), in_axes=(None, None, 0)))
_BATCH = 2048  # every traced batch is padded to this size: one compile per scene


def _pad(x, fill):
    x = np.asarray(x, np.float32)
    assert x.shape[0] <= _BATCH
    rest = np.broadcast_to(np.asarray(fill, np.float32), (_BATCH - x.shape[0],) + x.shape[1:])
    return jnp.asarray(np.concatenate([x, rest]))


def _trace(scene, origins, directions, times=None):
    """`scene.intersect` for up to 2048 rays through one jitted function (numpy results)."""
    origins = np.atleast_2d(np.asarray(origins, np.float32))
    n = origins.shape[0]
    directions = np.broadcast_to(np.asarray(directions, np.float32), origins.shape)
    times = np.zeros(n) if times is None else np.broadcast_to(times, (n,))
    si = _intersect(scene, _pad(origins, 0.0), _pad(directions, (0, 0, 1)), _pad(times, 0.0))
    return jax.tree.map(lambda x: np.asarray(x)[:n], si)


def _blocked(scene, origins, directions, t_max, times=None):
    """`scene.occluded` for up to 2048 rays through one jitted function (numpy results)."""
    origins = np.atleast_2d(np.asarray(origins, np.float32))
    n = origins.shape[0]
    times = np.zeros(n) if times is None else np.broadcast_to(times, (n,))
    out = _occluded(
        scene,
        _pad(origins, 0.0),
        _pad(np.broadcast_to(directions, origins.shape), (0, 0, 1)),
        _pad(np.broadcast_to(t_max, (n,)), 1.0),
        _pad(times, 0.0),
    )
    return np.asarray(out)[:n]


@pytest.fixture(scope="module")
def cornell():
    return scenes.cornell_box()


def _brute_force_hits(vertices, faces, origins, directions):
    """Closest hits by Moller-Trumbore over every triangle, float64: `(t, prim, b1, b2)`."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    o = np.asarray(origins, np.float64)[:, None, :]
    d = np.asarray(directions, np.float64)[:, None, :]
    p0, e1, e2 = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    pvec = np.cross(d, e2)
    det = np.sum(e1 * pvec, axis=-1)
    inv = 1.0 / np.where(np.abs(det) > 1e-15, det, np.inf)
    tvec = o - p0
    b1 = np.sum(tvec * pvec, axis=-1) * inv
    qvec = np.cross(tvec, e1)
    b2 = np.sum(d * qvec, axis=-1) * inv
    t = np.sum(e2 * qvec, axis=-1) * inv
    ok = (np.abs(det) > 1e-15) & (b1 >= 0) & (b2 >= 0) & (b1 + b2 <= 1) & (t > 1e-9)
    t = np.where(ok, t, np.inf)
    prim = np.argmin(t, axis=1)
    rows = np.arange(t.shape[0])
    t_sorted = np.sort(t, axis=1)
    return (
        t[rows, prim],
        np.where(np.isfinite(t[rows, prim]), prim, -1),
        b1[rows, prim],
        b2[rows, prim],
        t_sorted[:, 1],
    )


def _solid_angle(ref, tri) -> float:
    """Van Oosterom & Strackee (1983): `tan(Omega / 2) = |a.(b x c)| / (abc + ...)`."""
    a, b, c = (np.asarray(p, np.float64) - np.asarray(ref, np.float64) for p in tri)
    la, lb, lc = np.linalg.norm(a), np.linalg.norm(b), np.linalg.norm(c)
    numerator = abs(np.dot(a, np.cross(b, c)))
    denominator = la * lb * lc + np.dot(a, b) * lc + np.dot(a, c) * lb + np.dot(b, c) * la
    return 2.0 * math.atan2(numerator, denominator)


def _unit(x):
    x = np.asarray(x, np.float64)
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


# ----------------------------------------------------------------------------------
# Loading files
# ----------------------------------------------------------------------------------

_OBJ = """mtllib box.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
usemtl white
f 1 2 3
f 1 3 4
f 1 5 6
usemtl lamp
f 1 6 2
"""

_MTL = """newmtl white
Kd 0.73 0.71 0.68
newmtl lamp
Kd 0.1 0.2 0.3
Ke 17 12 4
"""


def _write(path, text):
    with open(path, "w") as f:
        f.write(text)
    return path


def _export(mesh_or_scene, path):
    data = mesh_or_scene.export(file_type=path.suffix[1:])
    with open(path, "wb" if isinstance(data, bytes) else "w") as f:
        f.write(data)
    return path


def _materials_by_name(scene):
    return dict(zip(scene.materials.names, range(scene.num_materials), strict=True))


def test_load_obj_with_mtl(tmp_path):
    _write(tmp_path / "box.mtl", _MTL)
    scene = load(_write(tmp_path / "box.obj", _OBJ))
    assert scene.num_triangles == 4
    ids = _materials_by_name(scene)
    assert set(ids) == {"white", "lamp"}
    white = scene.materials.bsdfs[ids["white"]]
    lamp = scene.materials.bsdfs[ids["lamp"]]
    assert isinstance(white, Lambert)
    np.testing.assert_allclose(white.albedo, [0.73, 0.71, 0.68], rtol=1e-6)
    np.testing.assert_allclose(lamp.albedo, [0.1, 0.2, 0.3], rtol=1e-6)
    np.testing.assert_allclose(scene.emission[ids["lamp"]], [17, 12, 4])
    np.testing.assert_allclose(scene.emission[ids["white"]], [0, 0, 0])
    assert np.sum(np.asarray(scene.material_ids) == ids["white"]) == 3
    assert scene.emitters.num_area == 1
    lamp_tri = int(scene.emitters.area.triangle_ids[0])
    assert int(scene.material_ids[lamp_tri]) == ids["lamp"]
    assert "box.obj" in scene.source
    with pytest.raises(SceneError, match="the scene has no camera"):
        scene.validate_for_rendering()


def test_obj_vertex_normals_and_two_sided_shading(tmp_path):
    """Shading normals interpolate the file's normals; the frame flips to the viewer's side."""
    obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0.6 0 0.8\nvn 0 0 1\nf 1//1 2//2 3//3\n"
    scene = load(_write(tmp_path / "n.obj", obj))
    n0, n1 = np.array([0, 0, 1.0]), np.array([0.6, 0, 0.8])
    si = _trace(scene, [[0.5, 0.25, 1.0], [0.2, 0.2, -1.0]], [[0, 0, -1.0], [0, 0, 1.0]])
    # Barycentrics of (0.5, 0.25): b1 = 0.5, b2 = 0.25, b0 = 0.25; of (0.2, 0.2): 0.2, 0.2, 0.6.
    np.testing.assert_allclose(si.uv, [[0.5, 0.25], [0.2, 0.2]], atol=1e-6)
    np.testing.assert_allclose(si.shading_normal[0], _unit(0.5 * n0 + 0.5 * n1), atol=1e-5)
    n_below = _unit(0.8 * n0 + 0.2 * n1)
    np.testing.assert_allclose(si.shading_normal[1], n_below, atol=1e-5)
    np.testing.assert_allclose(si.geometric_normal, [[0, 0, 1], [0, 0, 1]], atol=1e-6)
    # Seen from below, the (default Lambert 0.5) BSDF's frame is around -n_s.
    below = jax.tree.map(lambda x: jnp.asarray(x[1]), si)

    @jax.jit
    def shade(scene, si):
        s = scene.bsdf_sample(si, jnp.array([0.5, 0.3, 0.7]))
        wi, weight, pdf = s.wi, s.weight, s.pdf
        f_below = scene.bsdf_eval(si, jnp.array([0.0, 0.6, -0.8]))
        f_above = scene.bsdf_eval(si, jnp.array([0.0, 0.6, 0.8]))
        return (
            scene.shading_frame_normal(si),
            f_below,
            f_above,
            wi,
            weight,
            pdf,
            scene.bsdf_pdf(si, wi),
        )

    frame, f_below, f_above, wi, weight, pdf, pdf_again = shade(scene, below)
    np.testing.assert_allclose(frame, -n_below, atol=1e-5)
    np.testing.assert_allclose(f_below, 0.5 / np.pi, rtol=1e-6)
    np.testing.assert_allclose(f_above, 0.0)
    assert float(jnp.dot(wi, -n_below)) > 0
    np.testing.assert_allclose(weight, 0.5, rtol=1e-6)
    assert float(pdf) == pytest.approx(float(pdf_again), rel=1e-5)
    assert scene.emitters.area is None
    assert float(jnp.sum(scene.emitters.le(jnp.array(0), jnp.array([0.0, 0, 1])))) == 0.0
    flat = load(tmp_path / "n.obj", shading_normals="flat")
    assert flat.vertex_normals is None


@pytest.mark.parametrize("suffix", [".ply", ".stl"])
def test_load_ply_and_stl_use_the_default_material(tmp_path, suffix):
    path = _export(trimesh.creation.box(extents=(1.0, 2.0, 3.0)), tmp_path / f"box{suffix}")
    scene = load(path, default_material=Lambert(0.3))
    assert scene.num_triangles == 12
    assert scene.num_materials == 1
    np.testing.assert_allclose(scene.materials.bsdfs[0].albedo, [0.3, 0.3, 0.3])
    assert scene.emitters.area is None
    np.testing.assert_allclose(np.asarray(scene.areas).sum(), 2 * (2 + 3 + 6), rtol=1e-5)
    lo, hi = scene.bounds()
    np.testing.assert_allclose(hi - lo, [1, 2, 3], rtol=1e-6)
    assert scene.vertex_normals is None  # flat: the file has no normals
    smooth = load(path, shading_normals="smooth")
    assert smooth.vertex_normals is not None
    np.testing.assert_allclose(np.linalg.norm(smooth.vertex_normals, axis=1), 1.0, rtol=1e-6)


def test_load_glb_keeps_per_geometry_materials_and_transforms(tmp_path):
    from trimesh.visual.material import PBRMaterial

    a = trimesh.creation.box()
    b = trimesh.creation.box()
    a.visual = trimesh.visual.TextureVisuals(
        material=PBRMaterial(name="white", baseColorFactor=[0.73, 0.71, 0.68, 1.0])
    )
    b.visual = trimesh.visual.TextureVisuals(
        material=PBRMaterial(
            name="lamp", baseColorFactor=[0.1, 0.1, 0.1, 1.0], emissiveFactor=[0.9, 0.5, 0.25]
        )
    )
    sc = trimesh.Scene()
    sc.add_geometry(a, geom_name="a")
    sc.add_geometry(
        b, geom_name="b", transform=trimesh.transformations.translation_matrix([0, 5, 0])
    )
    scene = load(_export(sc, tmp_path / "two.glb"))
    assert scene.num_triangles == 24
    ids = _materials_by_name(scene)
    np.testing.assert_allclose(
        scene.materials.bsdfs[ids["white"]].albedo, [0.73, 0.71, 0.68], atol=1 / 255
    )
    np.testing.assert_allclose(scene.emission[ids["lamp"]], [0.9, 0.5, 0.25], rtol=1e-6)
    lamp_tris = np.asarray(scene.material_ids) == ids["lamp"]
    lamp_vertices = np.asarray(scene.vertices)[np.asarray(scene.faces)[lamp_tris]]
    np.testing.assert_allclose(lamp_vertices.reshape(-1, 3).mean(axis=0), [0, 5, 0], atol=1e-6)
    assert scene.emitters.num_area == 12


# ----------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------


def test_missing_file(tmp_path):
    with pytest.raises(
        SceneError, match=r"Could not read the scene file .*nothere\.obj.*no such file"
    ):
        load(tmp_path / "nothere.obj")


def test_unsupported_format_lists_the_supported_ones(tmp_path):
    path = _write(tmp_path / "scene.fbx", "not really")
    with pytest.raises(
        SceneError, match=r"scene\.fbx.*unsupported format '\.fbx'.*\.obj, \.ply, \.stl, \.glb"
    ):
        load(path)


def test_unreadable_file(tmp_path):
    path = tmp_path / "broken.glb"
    path.write_bytes(b"\x00\x01 definitely not a glb")
    with pytest.raises(SceneError, match=r"broken\.glb.*not a valid GLB file"):
        load(path)


def test_nan_vertices(tmp_path):
    path = _write(tmp_path / "nan.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(
        SceneError, match=r"nan\.obj.*1 vertices have NaN or infinite coordinates.*vertex 2"
    ):
        load(path)
    with pytest.raises(SceneError, match="Scene.from_arrays: 1 vertices have NaN or infinite"):
        Scene.from_arrays([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]], [[0, 1, 2]], 0, [Lambert(0.5)])


def test_faces_referencing_missing_vertices(tmp_path):
    path = _write(tmp_path / "bad.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(SceneError, match=r"bad\.obj.*faces that reference missing vertices"):
        load(path)
    mesh = trimesh.Trimesh(vertices=np.eye(3), faces=[[0, 1, 5]], process=False)
    ply = _export(mesh, tmp_path / "bad.ply")
    with pytest.raises(
        SceneError, match=r"bad\.ply.*1 faces reference missing vertices.*face 0.*only 3 vertices"
    ):
        load(ply)
    with pytest.raises(SceneError, match=r"faces reference missing vertices.*\[0, 1, -1\]"):
        Scene.from_arrays(np.eye(3), [[0, 1, -1]], 0, [Lambert(0.5)])


def test_degenerate_triangles_are_dropped_with_a_count(tmp_path):
    obj = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n"
    with pytest.warns(
        UserWarning, match=r"degen\.obj': dropped 2 degenerate \(zero-area\) triangles of 3"
    ):
        scene = load(_write(tmp_path / "degen.obj", obj))
    assert scene.num_triangles == 1
    with pytest.warns(UserWarning, match="dropped 1 degenerate"):
        with pytest.raises(SceneError, match="every triangle is degenerate"):
            Scene.from_arrays([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 1, 2]], 0, [Lambert(0.5)])


def test_negative_radiance(tmp_path):
    _write(tmp_path / "neg.mtl", "newmtl lamp\nKd 0.5 0.5 0.5\nKe 1 -1 1\n")
    path = _write(
        tmp_path / "neg.obj", "mtllib neg.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl lamp\nf 1 2 3\n"
    )
    with pytest.raises(
        SceneError, match=r"neg\.obj': material 0 \('lamp'\) has a negative emitted radiance"
    ):
        load(path)
    tri = ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], 0, [Lambert(0.5)])
    with pytest.raises(SceneError, match="point light has a negative"):
        Scene.from_arrays(*tri, emitters=[PointLights([0, 0, 1], [1.0, -2.0, 1.0])])
    with pytest.raises(SceneError, match="sky has a negative"):
        Scene.from_arrays(*tri, emitters=[ConstantSky(-1.0)])


def test_albedo_outside_the_unit_interval(tmp_path):
    _write(tmp_path / "hot.mtl", "newmtl hot\nKd 1.5 0.5 0.5\n")
    path = _write(
        tmp_path / "hot.obj", "mtllib hot.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl hot\nf 1 2 3\n"
    )
    with pytest.raises(
        SceneError, match=r"hot\.obj.*'hot' the albedo \[1\.5, 0\.5, 0\.5\] outside \[0, 1\]"
    ):
        load(path)
    with pytest.raises(SceneError, match=r"from_arrays: material 1 .* has ks .* outside \[0, 1\]"):
        Scene.from_arrays(
            [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], 0, [Lambert(0.5), Phong(0.2, 1.2, 10.0)]
        )


def test_material_id_without_material():
    with pytest.raises(
        SceneError, match=r"triangle 1 has material id 2, which has no material \(2 materials"
    ):
        Scene.from_arrays(
            [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
            [[0, 1, 2], [1, 3, 2]],
            [0, 2],
            [Lambert(0.5), Lambert(0.1)],
        )


def test_empty_scenes(tmp_path):
    with pytest.raises(SceneError, match=r"empty\.obj' is empty: it has no triangles"):
        load(_write(tmp_path / "empty.obj", "# nothing\nv 0 0 0\n"))
    with pytest.raises(SceneError, match="the scene is empty"):
        Scene.from_arrays(np.zeros((3, 3)), np.zeros((0, 3), int), 0, [Lambert(0.5)])
    with pytest.raises(SceneError, match="the scene is empty"):
        Scene.from_meshes([])


def test_a_scene_without_light_cannot_be_rendered():
    camera = Camera.look_at((0, 0, 3), (0, 0, 0))
    scene = Scene.from_arrays(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], 0, [Lambert(0.5)], camera=camera
    )
    assert not scene.emitters.has_lights
    with pytest.raises(SceneError, match="Scene.from_arrays: the scene has no light: "):
        scene.validate_for_rendering()
    lit = Scene.from_arrays(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
        [[0, 1, 2]],
        0,
        [Lambert(0.5)],
        emitters=[ConstantSky(1.0)],
        camera=camera,
    )
    assert lit.validate_for_rendering() is lit


def test_with_emitters_adds_lights_to_a_built_scene():
    camera = Camera.look_at((0, 0, 3), (0, 0, 0))
    scene = Scene.from_arrays(
        [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], 0, [Lambert(0.5)], camera=camera
    )
    lit = scene.with_emitters([PointLights([[0, 0, 2.0]], 3.0), ConstantSky(0.5)])
    assert lit.emitters.num_point == 1 and lit.emitters.sky is not None
    assert lit.validate_for_rendering() is lit and lit.bvh is scene.bvh
    more = lit.with_emitters([PointLights([[1, 0, 2.0]], 1.0)])
    assert more.emitters.num_point == 2
    with pytest.raises(SceneError, match="at most one ConstantSky"):
        lit.with_emitters([ConstantSky(1.0)])


# ----------------------------------------------------------------------------------
# Materials
# ----------------------------------------------------------------------------------


_QUAD = ([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]])
"""The unit square in z = 0, facing +z, as two triangles (one per material below)."""


@jax.jit
def _shade_from(scene, origins):
    """BSDF value, sampled weight and frame normal at the hits of rays along -z/+z."""
    sign = jnp.where(origins[:, 2] > 0, -1.0, 1.0)
    directions = jnp.stack([jnp.zeros_like(sign), jnp.zeros_like(sign), sign], axis=-1)
    si = scene.intersect(origins, directions)

    def one(si):
        wi = jnp.array([0.3, 0.0, 0.954]) * jnp.where(si.wo[2] > 0, 1.0, -1.0)
        sample = scene.bsdf_sample(si, jnp.array([0.5, 0.3, 0.7]))
        return scene.bsdf_eval(si, wi), sample.weight, sample.pdf, scene.shading_frame_normal(si)

    return jax.vmap(one)(si)


def test_one_sided_materials_are_black_from_behind(tmp_path):
    """A one-sided Lambert reflects from its front (the winding's side) only: seen from
    behind, `wo` is below its frame, so `f = 0` and sampling fails (Mitsuba's rule)."""
    v, f = _QUAD
    origins = jnp.array([[0.7, 0.2, 1.0], [0.2, 0.7, 1.0], [0.7, 0.2, -1.0], [0.2, 0.7, -1.0]])
    # Triangle 0 (hit at x > y) is material 0, one-sided; triangle 1 the default.
    scene = Scene.from_arrays(v, f, [0, 1], [Lambert(0.5), Lambert(0.5)], two_sided=[False, None])
    assert scene.materials.two_sided == (False, True)
    f_val, weight, pdf, frame = _shade_from(scene, origins)
    np.testing.assert_allclose(f_val[:2], 0.5 / np.pi, rtol=1e-6)  # both lit from the front
    np.testing.assert_allclose(f_val[2], 0.0)  # one-sided, from behind: black
    np.testing.assert_allclose(weight[2], 0.0)
    assert float(pdf[2]) == 0.0
    np.testing.assert_allclose(frame[2], [0, 0, 1])  # the frame is not flipped
    np.testing.assert_allclose(f_val[3], 0.5 / np.pi, rtol=1e-6)  # two-sided: lit from behind
    np.testing.assert_allclose(frame[3], [0, 0, -1])
    # The same through Mesh and load (one bool: every opaque material).
    meshes = [Mesh(v, f[:1], Lambert(0.5), two_sided=False), Mesh(v, f[1:], Lambert(0.5))]
    from_meshes = Scene.from_meshes(meshes)
    assert from_meshes.materials.two_sided == (False, True)
    obj = _write(tmp_path / "q.obj", "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    assert load(obj, two_sided=False).materials.two_sided == (False,)
    assert load(obj).materials.two_sided == (True,)


def test_two_sided_is_refused_for_dielectrics_and_checked():
    from mcrender.bsdf import Dielectric

    v, f = _QUAD
    glass = Scene.from_arrays(v, f, 0, [Dielectric(1.5)], two_sided=False)
    assert glass.materials.two_sided == (False,)
    assert Scene.from_arrays(v, f, 0, [Dielectric(1.5)], two_sided=True).materials.two_sided == (
        False,
    )  # one bool applies to the opaque materials only
    with pytest.raises(SceneError, match=r"material 0 .* is a Dielectric and cannot be two-sided"):
        Scene.from_arrays(v, f, 0, [Dielectric(1.5)], two_sided=[True])
    with pytest.raises(SceneError, match=r"one flag \(or None\) per material: got 2 for 1"):
        Scene.from_arrays(v, f, 0, [Lambert(0.5)], two_sided=[True, False])
    with pytest.raises(SceneError, match=r"has `two_sided` 'yes'"):
        Scene.from_arrays(v, f, 0, [Lambert(0.5)], two_sided=["yes"])


def _upper_directions(key, n):
    """Unit directions in the upper hemisphere, away from the horizon."""
    w = jax.random.normal(key, (n, 3))
    w = w.at[:, 2].set(jnp.abs(w[:, 2]) + 0.1)
    return w / jnp.linalg.norm(w, axis=-1, keepdims=True)


@jax.jit
def _dispatched_and_direct(table, ids, wi, wo, u):
    """The table's outputs per sample, and every BSDF's own outputs on all samples."""

    def by_table(k, a, b, c):
        s = table.sample(k, c, b)
        return table.eval(k, a, b), table.pdf(k, a, b), (s.wi, s.weight, s.pdf), table.is_delta(k)

    def direct(bsdf):
        def one(a, b, c):
            s = bsdf.sample(c, b)
            return bsdf.eval(a, b), bsdf.pdf(a, b), (s.wi, s.weight, s.pdf)

        return jax.vmap(one)(wi, wo, u)

    return jax.vmap(by_table)(ids, wi, wo, u), [direct(b) for b in table.bsdfs]


def test_material_table_dispatch_matches_each_bsdf():
    bsdfs = (
        Lambert(0.2),
        Phong(0.3, 0.4, 20.0),
        Lambert((0.1, 0.5, 0.9)),
        Mirror(0.8),
    )
    table = MaterialTable(bsdfs)
    n = 200
    keys = jax.random.split(jax.random.key(7), 4)
    ids = jax.random.randint(keys[0], (n,), 0, len(bsdfs))
    wi, wo = _upper_directions(keys[1], n), _upper_directions(keys[2], n)
    u = jax.random.uniform(keys[3], (n, 3))
    (f, pdf, (s_wi, s_w, s_pdf), delta), direct = _dispatched_and_direct(table, ids, wi, wo, u)
    for k, (ref_f, ref_pdf, (ref_wi, ref_w, ref_spdf)) in enumerate(direct):
        sel = np.asarray(ids) == k
        assert sel.any()
        np.testing.assert_allclose(f[sel], ref_f[sel], rtol=1e-5)
        np.testing.assert_allclose(pdf[sel], ref_pdf[sel], rtol=1e-5)
        np.testing.assert_allclose(s_wi[sel], ref_wi[sel], atol=1e-6)
        np.testing.assert_allclose(s_w[sel], ref_w[sel], rtol=1e-5)
        np.testing.assert_allclose(s_pdf[sel], ref_spdf[sel], rtol=1e-5)
        assert np.all(np.asarray(delta)[sel] == type(bsdfs[k]).is_delta)
    assert float(jnp.max(f)) > 0 and float(jnp.max(s_w)) > 0


def test_material_parameters_are_differentiable_per_material():
    """d/d(albedo_k) of sum_i f(id_i) = (number of samples with id k) / pi, per channel."""
    table = MaterialTable((Lambert(0.2), Lambert(0.4), Mirror(0.5), Lambert(0.6)))
    ids = jnp.array([0, 1, 1, 3, 3, 3, 2])
    w = jnp.tile(jnp.array([[0.0, 0.6, 0.8]]), (7, 1))

    def total(t):
        return jnp.sum(jax.vmap(t.eval)(ids, w, w))

    grads = jax.jit(jax.grad(total))(table)
    for k, count in ((0, 1), (1, 2), (3, 3)):
        np.testing.assert_allclose(grads.bsdfs[k].albedo, np.full(3, count / np.pi), rtol=1e-6)
    np.testing.assert_allclose(grads.bsdfs[2].reflectance, 0.0)


# ----------------------------------------------------------------------------------
# Ray queries
# ----------------------------------------------------------------------------------


def test_intersect_agrees_with_brute_force():
    rng = np.random.default_rng(11)
    centers = rng.uniform(-1, 1, (120, 3))
    vertices = (centers[:, None, :] + rng.normal(scale=0.25, size=(120, 3, 3))).reshape(-1, 3)
    faces = np.arange(360).reshape(-1, 3)
    ids = rng.integers(0, 2, 120)
    scene = Scene.from_arrays(
        vertices, faces, ids, [Lambert(0.5), Lambert(0.2)], emission=[[0, 0, 0], [1, 1, 1]]
    )
    origins = rng.normal(size=(300, 3)) * 3.0
    directions = _unit(rng.uniform(-1, 1, (300, 3)) * 0.6 - origins / 3.0)
    si = _trace(scene, origins, directions)
    t, prim, b1, b2, second = _brute_force_hits(scene.vertices, scene.faces, origins, directions)
    hit = prim >= 0
    assert 50 < hit.sum() < 300
    gap = np.where(hit & np.isfinite(second), second - np.where(hit, t, 0.0), np.inf)
    clear = ~hit | (gap > 1e-4 * np.maximum(np.where(hit, t, 1.0), 1.0))  # skip near-ties
    np.testing.assert_array_equal(np.asarray(si.hit)[clear], hit[clear])
    np.testing.assert_array_equal(np.asarray(si.triangle_id)[clear], prim[clear])
    m = clear & hit
    np.testing.assert_allclose(np.asarray(si.t)[m], t[m], rtol=1e-4)
    np.testing.assert_allclose(np.asarray(si.uv)[m], np.stack([b1, b2], -1)[m], atol=1e-4)
    np.testing.assert_allclose(si.position[m], (origins + t[:, None] * directions)[m], atol=1e-4)
    v, f = np.asarray(scene.vertices, np.float64), np.asarray(scene.faces)
    n = _unit(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]))
    np.testing.assert_allclose(si.geometric_normal[m], n[prim[m]], atol=1e-5)
    np.testing.assert_array_equal(
        np.asarray(si.material_id)[m], np.asarray(scene.material_ids)[prim[m]]
    )
    # One-sided emission: material 1 emits (1, 1, 1) towards the front only.
    front = np.sum(n[prim] * -directions, axis=-1) > 0
    emits = m & (np.asarray(scene.material_ids)[np.maximum(prim, 0)] == 1)
    np.testing.assert_allclose(np.asarray(si.emission)[emits & front], 1.0)
    np.testing.assert_allclose(np.asarray(si.emission)[~(emits & front)], 0.0)
    # occluded(t_max) agrees with the closest hit.
    t_max = np.where(hit, t, 10.0) * np.where(rng.uniform(size=300) < 0.5, 0.99, 1.01)
    blocked = _blocked(scene, origins, directions, t_max)
    np.testing.assert_array_equal(blocked[clear], (hit & (t < t_max))[clear])


def test_moving_mesh_is_hit_where_it_is_at_the_ray_time():
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    faces = [[0, 1, 2], [0, 2, 3]]
    ground = Mesh(quad * 10 + [0, 0, -5], faces, material=Lambert(0.5), name="ground")
    mover = Mesh(quad * 0.5, faces, material=Lambert(0.8), velocity=(4.0, 0.0, 0.0), name="mover")
    scene = Scene.from_meshes([ground, mover])
    assert len(scene.moving) == 1 and scene.moving[0].first == 2
    origins = np.array([[0.0, 0, 3], [2.0, 0, 3], [2.0, 0, 3]])
    down = np.array([0.0, 0, -1])
    si = _trace(scene, origins, down, np.array([0.0, 0.0, 0.5]))
    np.testing.assert_array_equal(np.asarray(si.material_id), [1, 0, 1])
    np.testing.assert_allclose(si.t, [3.0, 8.0, 3.0], rtol=1e-6)
    np.testing.assert_allclose(si.position[2], [2.0, 0.0, 0.0], atol=1e-6)
    blocked = _blocked(scene, origins, down, 5.0, np.array([0.0, 0.0, 0.5]))
    np.testing.assert_array_equal(blocked, [True, False, True])
    with pytest.raises(SceneError, match="moving mesh emits light"):
        Scene.from_meshes(
            [ground, Mesh(quad, faces, emission=1.0, velocity=(1, 0, 0), name="lamp")]
        )


# ----------------------------------------------------------------------------------
# The Cornell box
# ----------------------------------------------------------------------------------


def test_cornell_box_is_closed_except_the_front(cornell):
    """From random interior points, every ray heading away from the opening (d_z > 0) hits."""
    rng = np.random.default_rng(5)
    n = 2000
    origins = rng.uniform([0.01, 0.01, 0.01], [0.54, 0.54, 0.55], (n, 3))
    directions = _unit(rng.normal(size=(n, 3)))
    directions[:, 2] = np.abs(directions[:, 2])
    si = _trace(cornell, origins, directions)
    assert np.all(si.hit)
    # ... while the front is open: rays heading out through z = 0 escape (from above the
    # blocks, aimed at the opening's middle).
    front = np.tile([[0.278, 0.4, 0.3]], (100, 1))
    towards = _unit(
        np.stack([rng.uniform(-0.2, 0.2, 100), rng.uniform(-0.2, 0.1, 100), -np.ones(100)], -1)
    )
    out = _trace(cornell, front, towards)
    assert not np.any(out.hit)


def test_cornell_box_light_is_as_published(cornell):
    area = cornell.emitters.area
    assert area.count == 2
    np.testing.assert_allclose(float(jnp.sum(area.areas)), 0.130 * 0.105, rtol=1e-5)
    corners = np.asarray(area.triangles).reshape(-1, 3)
    np.testing.assert_allclose(corners.min(axis=0), [0.213, 0.5487, 0.227], atol=1e-6)
    np.testing.assert_allclose(corners.max(axis=0), [0.343, 0.5487, 0.332], atol=1e-6)
    np.testing.assert_allclose(area.normals, [[0, -1, 0], [0, -1, 0]], atol=1e-6)
    np.testing.assert_allclose(area.radiance, [[17, 12, 4]])
    power = np.pi * 0.130 * 0.105 * np.array([17, 12, 4])
    np.testing.assert_allclose(cornell.emitters.total_power(), power, rtol=1e-5)
    cornell.validate_for_rendering()


def test_cornell_box_walls_and_camera(cornell):
    assert cornell.num_triangles == 32
    cam = cornell.camera
    np.testing.assert_allclose(cam.eye, [0.278, 0.273, -0.8], atol=1e-7)
    np.testing.assert_allclose(cam.forward, [0, 0, 1], atol=1e-7)
    assert float(cam.fov) == pytest.approx(2 * math.degrees(math.atan(12.5 / 35.0)), rel=1e-5)
    # Rays from the room's center: +x reaches the red (left) wall, -x the green one, all
    # seen from their front (the walls face the inside).
    center = np.tile([[0.278, 0.45, 0.2]], (4, 1))
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    si = _trace(cornell, center, dirs)
    albedo = [np.asarray(cornell.materials.bsdfs[int(k)].albedo) for k in si.material_id]
    np.testing.assert_allclose(albedo[0], [0.63, 0.065, 0.05])
    np.testing.assert_allclose(albedo[1], [0.14, 0.45, 0.091])
    assert np.all(np.sum(si.geometric_normal * dirs, axis=-1) < 0)
    np.testing.assert_allclose(si.t[3], 0.5592 - 0.2, rtol=1e-5)  # the back wall, z = 559.2 mm


def test_cornell_camera_center_ray(cornell):
    """The image-center ray grazes the tall block's front face 13 mm inside its corner.

    Its hit lies on the published face (265, 296) -> (423, 247) at x = 278 mm, i.e.
    z = 296 - 49 * 13 / 158 mm; rays through the upper image center reach the back wall.
    """
    cam = cornell.camera
    assert cam.resolution == (256, 256)
    rays = [cam.generate_ray(jnp.array(xy)) for xy in ([128.0, 128.0], [128.0, 81.0])]
    si = _trace(cornell, [r[0] for r in rays], [r[1] for r in rays])
    tall_block = (296 - 49 * 13 / 158) * 1e-3
    np.testing.assert_allclose(si.position[0], [0.278, 0.273, tall_block], atol=1e-5)
    np.testing.assert_allclose(si.position[1, 2], 0.5592, atol=1e-6)  # the back wall
    np.testing.assert_allclose(si.geometric_normal[1], [0, 0, -1], atol=1e-6)


def test_builtin_scenes():
    box = scenes.furnace_box(albedo=0.3, emission=2.0)
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    centroids = v[f].mean(axis=1)
    assert box.num_triangles == 12
    assert np.all(np.sum(np.asarray(box.geometric_normals) * -centroids, axis=-1) > 0)  # inward
    assert box.emitters.num_area == 12
    np.testing.assert_allclose(box.emission, [[2.0, 2.0, 2.0]])
    box.validate_for_rendering()
    ao = scenes.ao_scene()
    assert ao.num_triangles == 1302 and ao.emitters.sky is not None
    ao.validate_for_rendering()


def test_large_mesh_has_over_100k_triangles():
    scene = scenes.large_mesh()
    assert scene.num_triangles >= 100_000
    assert scene.vertex_normals is not None
    scene.validate_for_rendering()


# ----------------------------------------------------------------------------------
# Emitters: the light sampler's pdfs
# ----------------------------------------------------------------------------------

# Two triangle lights (the second seen from behind), a point light and a sky.
_LIGHT_TRIS = np.array(
    [
        [[-0.5, 1.0, -0.4], [0.7, 1.2, -0.2], [0.1, 0.9, 0.8]],  # faces down to the origin
        [[1.5, 0.2, 0.0], [1.6, 0.9, 0.1], [1.4, 0.5, 0.9]],  # faces away from the origin
    ]
)
_REF = np.array([0.05, -0.1, 0.1])


@pytest.fixture(scope="module")
def light_scene():
    v = _LIGHT_TRIS.reshape(-1, 3)
    f = np.arange(6).reshape(2, 3)
    # Orient: the first faces the reference point, the second away from it.
    for k, sign in ((0, 1.0), (1, -1.0)):
        n = np.cross(v[f[k, 1]] - v[f[k, 0]], v[f[k, 2]] - v[f[k, 0]])
        if sign * np.dot(n, _REF - v[f[k, 0]]) < 0:
            f[k, [1, 2]] = f[k, [2, 1]]
    return Scene.from_arrays(
        v,
        f,
        [0, 1],
        [Lambert(0.0), Lambert(0.0)],
        emission=[[1.0, 2.0, 3.0], [4.0, 4.0, 4.0]],
        emitters=[PointLights([0.0, 3.0, 0.0], 5.0), ConstantSky(0.25)],
    )


_NUM_LIGHT_SAMPLES = 40_000


@pytest.fixture(scope="module")
def light_samples(light_scene):
    """`(u, sample_li(u, _REF))` for 40,000 uniforms (fixed seed), shared by the tests."""
    u = jax.random.uniform(jax.random.key(123), (_NUM_LIGHT_SAMPLES, 3))
    return u, _sample_li(light_scene, u, jnp.asarray(_REF, jnp.float32))


def test_sample_li_solid_angle_matches_the_closed_form(light_scene, light_samples):
    """E[1{light = j} / pdf] = Omega_j for each triangle light j (z-test).

    With `pdf` including the selection probability, the indicator-weighted inverse pdf
    estimates the solid angle the triangle subtends; the reference is Van Oosterom &
    Strackee's closed form. Each of the two z-tests uses |z| < 4.89 (two-sided false
    alarm 1e-6 each, 2e-6 for the test), the standard error from the samples
    themselves; fixed seed.
    """
    n = _NUM_LIGHT_SAMPLES
    _, ls = light_samples
    p = light_scene.emitters.num_point
    pdf = np.asarray(ls.pdf, np.float64)
    light = np.asarray(ls.light)
    assert np.all(pdf > 0)
    z_crit = stats.norm.isf(1e-6 / 2)
    for j in range(2):
        x = np.where(light == p + j, 1.0 / pdf, 0.0)
        omega = _solid_angle(_REF, _LIGHT_TRIS[j])
        z = (x.mean() - omega) / (x.std(ddof=1) / math.sqrt(n))
        assert abs(z) < z_crit, (j, x.mean(), omega, z)
    # One-sided emission: the light seen from behind sends nothing, the other its L_e.
    radiance = np.asarray(ls.radiance)
    np.testing.assert_allclose(
        radiance[light == p], np.broadcast_to([1, 2, 3], radiance[light == p].shape)
    )
    np.testing.assert_allclose(radiance[light == p + 1], 0.0)
    # Point light: delta, radiance I / d^2, pdf = its selection probability.
    point = light == 0
    assert point.any() and np.all(np.asarray(ls.is_delta)[point])
    d2 = np.sum((np.array([0.0, 3.0, 0.0]) - _REF) ** 2)
    np.testing.assert_allclose(radiance[point], 5.0 / d2, rtol=1e-5)
    np.testing.assert_allclose(
        pdf[point], light_scene.emitters.selection.pmf(jnp.array(0)), rtol=1e-6
    )
    # Selection by power: empirical frequencies match the pmf (chi-square, alpha 1e-6).
    pmf = np.asarray(light_scene.emitters.selection.pmf(jnp.arange(4)), np.float64)
    counts = np.bincount(light, minlength=4)
    assert stats.chisquare(counts, pmf / pmf.sum() * n).pvalue > 1e-6


def test_uniform_light_selection():
    tri = ([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], [[0, 1, 2], [0, 2, 3]], [0, 1])
    lights = [PointLights([[0, 0, 5], [0, 5, 0]], [[1.0] * 3, [100.0] * 3]), ConstantSky(0.1)]
    materials, emission = [Lambert(0.0), Lambert(0.5)], [[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]
    uniform = Scene.from_arrays(
        *tri, materials, emission=emission, emitters=lights, light_selection="uniform"
    )
    assert uniform.emitters.num_lights == 4  # two points, one emissive triangle, the sky
    np.testing.assert_allclose(uniform.emitters.selection.pmf(jnp.arange(4)), 0.25, rtol=1e-6)
    by_power = Scene.from_arrays(*tri, materials, emission=emission, emitters=lights)
    pmf = np.asarray(by_power.emitters.selection.pmf(jnp.arange(4)))
    power = np.asarray(by_power.emitters.light_powers())[:, 1]
    np.testing.assert_allclose(pmf, power / power.sum(), rtol=1e-5)
    with pytest.raises(ValueError, match="light selection `strategy` must be"):
        Scene.from_arrays(*tri, materials, emission=emission, light_selection="random")


def test_pdf_li_agrees_with_sample_li(light_scene, light_samples):
    n = 2000
    ref = jnp.asarray(_REF, jnp.float32)
    ls = jax.tree.map(lambda x: x[:n], light_samples[1])
    area = light_scene.emitters.area
    p = light_scene.emitters.num_point
    light = np.asarray(ls.light)
    is_area = (light >= p) & (light < p + area.count)
    # By the sampled point and triangle.
    tri = jnp.asarray(area.triangle_ids)[jnp.clip(ls.light - p, 0, area.count - 1)]
    direct = jax.vmap(light_scene.emitters.pdf_li, in_axes=(None, 0, 0))(ref, ls.point, tri)
    np.testing.assert_allclose(np.asarray(direct)[is_area], np.asarray(ls.pdf)[is_area], rtol=1e-5)
    # By tracing the sampled direction: the hit's pdf_li is the sample's pdf (area and sky).
    si = _trace(light_scene, np.broadcast_to(_REF, (n, 3)), ls.direction)
    traced = np.asarray(_pdf_li(light_scene, ref, si))
    is_sky = light == p + area.count
    assert np.all(si.hit[is_area])
    np.testing.assert_array_equal(si.triangle_id[is_area], np.asarray(tri)[is_area])
    np.testing.assert_allclose(traced[is_area], np.asarray(ls.pdf)[is_area], rtol=1e-3)
    escaped = is_sky & ~si.hit
    assert escaped.sum() > 50
    np.testing.assert_allclose(traced[escaped], np.asarray(ls.pdf)[escaped], rtol=1e-6)
    sky_pmf = float(light_scene.emitters.selection.pmf(jnp.array(p + area.count)))
    np.testing.assert_allclose(traced[escaped], sky_pmf / (4 * np.pi), rtol=1e-6)


def _floor_interaction(points):
    """Surface interactions on the plane y = 0 (normal +y), built by hand."""
    n = points.shape[0]
    up = jnp.tile(jnp.array([[0.0, 1.0, 0.0]]), (n, 1))
    zeros = jnp.zeros(n)
    return SurfaceInteraction(
        hit=jnp.ones(n, bool),
        t=jnp.ones(n),
        position=jnp.asarray(points, jnp.float32),
        geometric_normal=up,
        shading_normal=up,
        wo=up,
        uv=jnp.zeros((n, 2)),
        triangle_id=jnp.zeros(n, jnp.int32),
        material_id=jnp.zeros(n, jnp.int32),
        emission=jnp.zeros((n, 3)),
        time=zeros,
        offset_scale=jnp.full(n, 10.0),
    )


def test_visibility_of_light_samples():
    """A floor point under an opaque square sees none of the light above it; one beside it all.

    Also the regression for shadow rays that offset only their origin: they hit the light's
    own plane before the segment's end and report every sample as occluded.
    """
    square = np.array([[-0.5, 0, -0.5], [0.5, 0, -0.5], [0.5, 0, 0.5], [-0.5, 0, 0.5]])
    faces = np.array([[0, 2, 1], [0, 3, 2]])  # facing +y
    meshes = [
        Mesh(square * 20, faces, material=Lambert(0.5), name="floor"),
        Mesh(square * 2 + [0, 1, 0], faces, material=Lambert(0.5), name="blocker"),
        Mesh(square + [0, 2, 0], faces[:, ::-1], material=Lambert(0.0), emission=5.0, name="lamp"),
    ]
    scene = Scene.from_meshes(meshes)
    m = 64
    points = np.concatenate([np.zeros((m, 3)), np.tile([[5.0, 0.0, 0.0]], (m, 1))])
    u = jax.random.uniform(jax.random.key(9), (m, 3))
    u = jnp.concatenate([u, u])

    @jax.jit
    def visible(scene, u, points):
        si = _floor_interaction(points)
        ls = jax.vmap(scene.sample_li)(u, si.position)
        return scene.visible(si, ls), ls.radiance

    seen, radiance = visible(scene, u, jnp.asarray(points, jnp.float32))
    assert np.all(np.asarray(radiance) == 5.0)
    assert not np.any(np.asarray(seen)[:m])
    assert np.all(np.asarray(seen)[m:])


def test_emission_is_differentiable(light_scene, light_samples):
    """Gradients of emitted and light-sampled radiance with respect to the radiance table.

    `le` of the front of light 0 and the back of light 1 has gradient (1, 0); the
    light-sampling estimate `sum_i L(y_i) / pdf_i` has gradient `sum_i 1{light 0} / pdf_i`
    for light 0 (the selection probabilities are constants) and 0 for the back-facing one.
    """
    wo = _unit(_REF - _LIGHT_TRIS.mean(axis=1))
    u = light_samples[0][:256]
    ref = jnp.asarray(_REF, jnp.float32)

    @jax.jit
    def seen(radiance):
        em = eqx.tree_at(lambda e: e.area.radiance, light_scene.emitters, radiance)
        le = em.le(jnp.array(0), wo[0])[0] + em.le(jnp.array(1), wo[1])[0]
        ls = jax.vmap(em.sample_li, in_axes=(0, None))(u, ref)
        is_area = (ls.light >= 1) & (ls.light < 3)
        return le, jnp.sum(jnp.where(is_area, ls.radiance[:, 1] / ls.pdf, 0.0))

    radiance = light_scene.emitters.area.radiance
    g_le, g_li = jax.jacrev(seen)(radiance)
    np.testing.assert_allclose(g_le, [[1, 0, 0], [0, 0, 0]])
    ls = jax.tree.map(lambda x: x[:256], light_samples[1])
    expected = np.sum(np.where(np.asarray(ls.light) == 1, 1.0 / np.asarray(ls.pdf), 0.0))
    np.testing.assert_allclose(g_li, [[0, expected, 0], [0, 0, 0]], rtol=1e-5)
    rescaled = jax.jit(lambda scene, r: scene.with_emission(1, r))(light_scene, jnp.full(3, 8.0))
    np.testing.assert_allclose(rescaled.emission[1], [8, 8, 8])
    pmf_old = light_scene.emitters.selection.pmf(jnp.array(2))
    assert float(rescaled.emitters.selection.pmf(jnp.array(2))) > float(pmf_old)
