"""Tests of mcrender.camera: pinhole and thin-lens ray generation, projection, importance."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcrender import stats
from mcrender.camera import Camera, CameraError

EYE = (1.0, 2.0, 3.0)
TARGET = (-0.5, 1.0, -2.0)
FOV = 50.0
RESOLUTION = (64, 48)


def _camera(**kwargs) -> Camera:
    return Camera.look_at(EYE, TARGET, (0.0, 1.0, 0.0), fov=FOV, resolution=RESOLUTION, **kwargs)


_rays = jax.jit(
    jax.vmap(lambda cam, xy, ul, ut: cam.generate_ray(xy, ul, ut), in_axes=(None, 0, 0, 0))
)
_pinhole_rays = jax.jit(jax.vmap(lambda cam, xy: cam.generate_ray(xy), in_axes=(None, 0)))


def _angle(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return math.degrees(math.acos(np.clip(cos, -1.0, 1.0)))


def test_center_ray_follows_the_view_direction():
    cam = _camera()
    origin, direction, time = cam.generate_ray(jnp.array([32.0, 24.0]))
    view = np.subtract(TARGET, EYE) / np.linalg.norm(np.subtract(TARGET, EYE))
    np.testing.assert_allclose(origin, EYE, atol=1e-6)
    np.testing.assert_allclose(direction, view, atol=1e-6)
    assert float(time) == 0.0


def test_edge_rays_span_the_field_of_view():
    """Top/bottom edge rays are `fov` apart; left/right `2 atan(aspect tan(fov/2))`."""
    cam = _camera()
    w, h = RESOLUTION
    xy = jnp.array([[w / 2, 0.0], [w / 2, h], [0.0, h / 2], [w, h / 2], [0.0, 0.0], [w, h]])
    _, d, _ = _pinhole_rays(cam, xy)
    aspect = w / h
    horizontal = 2 * math.degrees(math.atan(aspect * math.tan(math.radians(FOV / 2))))
    assert _angle(d[0], d[1]) == pytest.approx(FOV, abs=1e-4)
    assert _angle(d[2], d[3]) == pytest.approx(horizontal, abs=1e-4)
    # The corner ray's angle to the axis: tan = sqrt(tx^2 + ty^2).
    t = math.tan(math.radians(FOV / 2))
    corner = math.degrees(math.atan(t * math.hypot(1.0, aspect)))
    view = np.subtract(TARGET, EYE)
    assert _angle(d[4], view) == pytest.approx(corner, abs=1e-4)
    assert _angle(d[5], view) == pytest.approx(corner, abs=1e-4)


def _spans(cam) -> dict[str, float]:
    """The angles in degrees between opposite edge rays: horizontal, vertical, diagonal."""
    w, h = cam.resolution
    xy = jnp.array([[0.0, h / 2], [w, h / 2], [w / 2, 0.0], [w / 2, h], [0.0, 0.0], [w, h]])
    _, d, _ = _pinhole_rays(cam, xy)
    return dict(x=_angle(d[0], d[1]), y=_angle(d[2], d[3]), diagonal=_angle(d[4], d[5]))


@pytest.mark.parametrize("resolution", [(64, 48), (30, 50)])
@pytest.mark.parametrize("fov_axis", ["x", "y", "diagonal", "smaller", "larger"])
def test_fov_axis_chooses_the_image_axis_the_fov_spans(fov_axis, resolution):
    cam = Camera.look_at(EYE, TARGET, fov=FOV, fov_axis=fov_axis, resolution=resolution)
    landscape = resolution[0] > resolution[1]
    axis = {"smaller": "y" if landscape else "x", "larger": "x" if landscape else "y"}
    assert _spans(cam)[axis.get(fov_axis, fov_axis)] == pytest.approx(FOV, abs=1e-4)


def test_fov_axis_matches_mitsubas_horizontal_fov():
    """Mitsuba 3.9 reports `x_fov` 57.8224 (fov_axis y) and 36.6674 (diagonal) for fov 45
    on its default 768 x 576 film (read with `mi.traverse(sensor)['x_fov']`)."""
    for fov_axis, x_fov in (("y", 57.8224), ("diagonal", 36.6674), ("larger", 45.0)):
        cam = Camera.look_at(EYE, TARGET, fov=45.0, fov_axis=fov_axis, resolution=(768, 576))
        assert _spans(cam)["x"] == pytest.approx(x_fov, abs=1e-3)
    with pytest.raises(CameraError, match="`fov_axis` must be one of 'x', 'y'"):
        Camera.look_at(EYE, TARGET, fov=45.0, fov_axis="vertical")


def test_image_orientation_is_right_handed_and_upright():
    """Raster x grows along forward x up (the camera's right), raster y grows downwards."""
    cam = _camera()
    view = np.subtract(TARGET, EYE)
    right = np.cross(view, (0.0, 1.0, 0.0))
    _, d, _ = _pinhole_rays(cam, jnp.array([[60.0, 24.0], [32.0, 2.0]]))
    assert np.dot(d[0], right) > 0
    assert d[1][1] > np.asarray(cam.forward)[1]


def test_zero_aperture_equals_pinhole():
    cam = _camera(aperture_radius=0.0, focus_distance=2.0)
    xy = jax.random.uniform(jax.random.key(1), (64, 2)) * jnp.array([RESOLUTION], jnp.float32)
    u_lens = jax.random.uniform(jax.random.key(2), (64, 2))
    o, d, _ = _rays(cam, xy, u_lens, jnp.zeros(64))
    o_pin, d_pin, _ = _pinhole_rays(cam, xy)
    np.testing.assert_allclose(o, o_pin, atol=1e-6)
    np.testing.assert_allclose(d, d_pin, atol=2e-6)


def test_thin_lens_rays_of_a_pixel_meet_on_the_focal_plane():
    focus = 3.7
    radius = 0.25
    cam = _camera(aperture_radius=radius, focus_distance=focus)
    n = 256
    xy = jnp.broadcast_to(jnp.array([11.3, 40.6]), (n, 2))
    u_lens = jax.random.uniform(jax.random.key(3), (n, 2))
    o, d, _ = _rays(cam, xy, u_lens, jnp.zeros(n))
    o, d = np.asarray(o, np.float64), np.asarray(d, np.float64)
    eye = np.asarray(EYE)
    forward = np.asarray(cam.forward, np.float64)
    # Lens points lie on the lens disk (the plane through the eye normal to forward).
    offsets = o - eye
    np.testing.assert_allclose(offsets @ forward, 0.0, atol=1e-6)
    assert np.all(np.linalg.norm(offsets, axis=1) <= radius * (1 + 1e-5))
    assert np.max(np.linalg.norm(offsets, axis=1)) > 0.8 * radius
    # Every ray meets the focal plane dot(p - eye, forward) = focus at one point ...
    t = (focus - offsets @ forward) / (d @ forward)
    p = o + t[:, None] * d
    np.testing.assert_allclose(p, np.broadcast_to(p.mean(axis=0), p.shape), atol=2e-5)
    # ... which is where the pinhole ray through the same raster point meets it.
    _, d_pin, _ = cam.generate_ray(xy[0])
    d_pin = np.asarray(d_pin, np.float64)
    np.testing.assert_allclose(p[0], eye + focus / (d_pin @ forward) * d_pin, atol=2e-5)


def test_shutter_times():
    cam = _camera(shutter=(0.25, 0.75))
    u = jnp.array([0.0, 0.5, 0.999])
    xy = jnp.full((3, 2), 10.0)
    _, _, t = _rays(cam, xy, jnp.zeros((3, 2)), u)
    np.testing.assert_allclose(t, [0.25, 0.5, 0.7495], atol=1e-6)
    assert float(cam.generate_ray(xy[0])[2]) == 0.25


def test_project_inverts_generate_ray():
    cam = _camera()
    xy = jax.random.uniform(jax.random.key(4), (100, 2)) * jnp.array([RESOLUTION], jnp.float32)
    o, d, _ = _pinhole_rays(cam, xy)
    depth = jax.random.uniform(jax.random.key(5), (100, 1), minval=0.5, maxval=20.0)
    projected, visible = jax.vmap(cam.project)(o + depth * d)
    np.testing.assert_allclose(projected, xy, atol=2e-3)
    assert bool(jnp.all(visible))
    behind, visible_behind = cam.project(jnp.asarray(EYE) - 2.0 * cam.forward)
    assert not bool(visible_behind)


def test_importance_is_normalized_over_the_image():
    """`int W_e(w) cos theta dw = 1` by midpoint quadrature in (theta, phi) around forward.

    The integrand jumps at the image border, so the quadrature error is O(1/n) (3e-5
    observed at n = 800); the tolerance 2e-3 leaves ample margin and still catches a
    wrong normalization (a missing cos factor or aspect changes the total by > 1%).
    """
    cam = _camera()
    t = float(cam.tan_half_fov)
    theta_max = math.atan(t * math.hypot(1.0, cam.aspect)) * 1.01
    n = 800
    theta = (np.arange(n) + 0.5) * theta_max / n
    phi = (np.arange(2 * n) + 0.5) * 2 * np.pi / (2 * n)
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    local = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)
    frame = np.stack([np.asarray(cam.right), np.asarray(cam.up), np.asarray(cam.forward)])
    world = jnp.asarray((local @ frame).reshape(-1, 3), jnp.float32)
    importance = np.asarray(jax.jit(jax.vmap(cam.importance))(world), np.float64)
    d_omega = np.sin(th).ravel() * (theta_max / n) * (2 * np.pi / (2 * n))
    total = np.sum(importance * np.cos(th).ravel() * d_omega)
    assert total == pytest.approx(1.0, abs=2e-3)
    assert float(cam.importance(-cam.forward)) == 0.0


def test_with_resolution_keeps_the_vertical_fov():
    cam = _camera().with_resolution(10, 20)
    assert cam.resolution == (10, 20)
    assert float(cam.fov) == pytest.approx(FOV, rel=1e-5)
    assert cam.aspect == 0.5


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (dict(eye=(0, 0, 0), target=(0, 0, 0)), "`eye` and `target` coincide"),
        (dict(up=(0.0, 0.0, 2.0), target=(0, 0, 1)), "`up`.*parallel"),
        (dict(fov=180.0), "`fov` must lie in"),
        (dict(fov=0.0), "`fov` must lie in"),
        (dict(resolution=(0, 10)), "`resolution` must be two positive integers"),
        (dict(resolution=(10.5, 10)), "`resolution` must be two positive integers"),
        (dict(aperture_radius=-0.1), "`aperture_radius` must be finite and >= 0"),
        (dict(focus_distance=0.0), "`focus_distance` must be finite and > 0"),
        (dict(shutter=(1.0, 0.0)), "`shutter` must be finite with t_open <= t_close"),
        (dict(eye=(0, float("nan"), 0)), "`eye` must be a finite 3-vector"),
    ],
)
def test_invalid_cameras_raise(kwargs, message):
    args = dict(eye=(0, 0, -1), target=(0, 0, 0), up=(0, 1, 0))
    args.update(kwargs)
    eye, target, up = args.pop("eye"), args.pop("target"), args.pop("up")
    with pytest.raises(CameraError, match=message):
        Camera.look_at(eye, target, up, **args)


def test_generate_ray_is_differentiable_in_the_aperture():
    """d origin / d aperture_radius is the lens offset direction, finite."""
    cam = _camera(aperture_radius=0.1, focus_distance=2.0)

    def lens_x(radius):
        c = dataclasses.replace(cam, aperture_radius=radius)
        o, _, _ = c.generate_ray(jnp.array([5.0, 5.0]), jnp.array([0.9, 0.5]), None)
        return jnp.dot(o - c.eye, c.right)

    g = jax.grad(lens_x)(jnp.float32(0.1))
    assert np.isfinite(float(g)) and float(g) > 0


# ----------------------------------------------------------------------------------
# The camera as the end of a connection (light tracing, BDPT)
# ----------------------------------------------------------------------------------

_sample_wi = jax.jit(
    jax.vmap(lambda cam, x, u, m: cam.sample_wi(x, u, m), in_axes=(None, 0, 0, None))
)


def test_we_is_normalized_over_film_and_lens():
    # ∫_S² W_e(ω) cos θ 1[ω reaches the film] dω = 1 / A_lens (pinhole: 1), by Monte Carlo
    # with uniform directions (p = 1/4π); the estimator's own variance sets the threshold
    # (|z| < 4.5: two-sided false-alarm rate 7e-6 per camera).
    n = 400_000
    for cam in (_camera(), _camera(aperture_radius=0.2, focus_distance=4.0)):
        u = jax.random.uniform(jax.random.key(21), (n, 2))
        w = jax.vmap(lambda q: jnp.stack(_sphere(q)))(u)
        raster, ahead = jax.vmap(cam.raster_of_ray, in_axes=(None, 0))(cam.eye, w)
        on = np.asarray(ahead & jax.vmap(cam.on_film)(raster))
        cos = np.asarray(w @ cam.forward)
        y = np.where(on, np.asarray(jax.vmap(cam.we)(w)) * cos * 4 * np.pi, 0.0)
        y = y * float(cam.lens_area())
        assert abs(y.mean() - 1.0) < 4.5 * y.std() / math.sqrt(n), (y.mean(), y.std())


def _sphere(u):
    z = 1.0 - 2.0 * u[0]
    r = jnp.sqrt(jnp.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * jnp.pi * u[1]
    return r * jnp.cos(phi), r * jnp.sin(phi), z


def test_sample_wi_round_trips_with_generate_ray():
    # A point on the ray through raster p (lens sample u) connects back to p with the
    # same lens sample: pinhole and thin lens alike; and to project() for the pinhole.
    rng = np.random.default_rng(22)
    xy = jnp.asarray(rng.uniform([0, 0], RESOLUTION, (500, 2)), jnp.float32)
    u_lens = jnp.asarray(rng.uniform(size=(500, 2)), jnp.float32)
    t = jnp.asarray(rng.uniform(1.0, 8.0, 500), jnp.float32)
    for cam in (_camera(), _camera(aperture_radius=0.15, focus_distance=3.0)):
        origin, direction, _ = _rays(cam, xy, u_lens, jnp.zeros(500))
        points = origin + t[:, None] * direction
        conn = _sample_wi(cam, points, u_lens, 0.0)
        np.testing.assert_allclose(conn.raster, xy, atol=2e-3)
        np.testing.assert_allclose(conn.point, origin, atol=1e-5)
        np.testing.assert_allclose(conn.direction, -direction, atol=1e-5)
        np.testing.assert_allclose(conn.distance, t, rtol=1e-5)
        # pdf = d² / (A_lens cos θ) and W_e / pdf = 1 / (A cos³ θ d²).
        cos = np.asarray(direction @ cam.forward)
        expected = np.asarray(t) ** 2 / (float(cam.lens_area()) * cos)
        np.testing.assert_allclose(conn.pdf, expected, rtol=1e-4)
        ratio = np.asarray(conn.importance) / np.asarray(conn.pdf)
        film = float(cam.film_area())
        np.testing.assert_allclose(ratio, 1.0 / (film * cos**3 * np.asarray(t) ** 2), rtol=1e-4)
    pinhole = _camera()
    conn = _sample_wi(pinhole, points, u_lens, 0.0)
    projected, visible = jax.vmap(pinhole.project)(points)
    np.testing.assert_allclose(conn.raster[visible], projected[visible], atol=1e-3)


def test_sample_wi_fails_behind_the_camera_and_off_the_film():
    cam = _camera()
    behind = jnp.asarray(EYE) - 2.0 * cam.forward
    conn = cam.sample_wi(behind, jnp.array([0.3, 0.6]))
    assert float(conn.importance) == 0.0 and float(conn.pdf) == 0.0
    # Just off the left edge: refused without a margin, accepted with one (filters).
    origin, direction, _ = cam.generate_ray(jnp.array([-0.4, 20.0]))
    point = origin + 3.0 * direction
    assert float(cam.sample_wi(point, jnp.zeros(2)).pdf) == 0.0
    assert float(cam.sample_wi(point, jnp.zeros(2), margin=0.5).pdf) > 0.0


def test_lens_points_of_sample_wi_are_uniform_on_the_disk():
    cam = _camera(aperture_radius=0.25, focus_distance=3.0)
    target = jnp.asarray(TARGET)

    def sample(key, n):  # lens points in the lens frame, mapped to the unit square
        u = jax.random.uniform(key, (n, 2))
        lens = _sample_wi(cam, jnp.broadcast_to(target, (n, 3)), u, 0.0).point - cam.eye[None]
        x = lens @ cam.right / 0.25
        y = lens @ cam.up / 0.25
        return jnp.stack([0.5 + 0.5 * x, 0.5 + 0.5 * y], -1)

    def pdf(p):  # uniform on the inscribed disk of the unit square
        inside = (p[:, 0] - 0.5) ** 2 + (p[:, 1] - 0.5) ** 2 < 0.25
        return jnp.where(inside, 4.0 / jnp.pi, 0.0)

    result = stats.chi2_test(
        sample,
        pdf,
        "square",
        key=jax.random.key(23),
        num_samples=100_000,
        resolution=(16, 16),
        significance=1e-3,
        quadrature_points=8,
    )
    assert result.passed, result


def test_pdf_we_is_the_density_of_generate_ray():
    # Uniform raster points give directions of density 1 / (A cos³ θ): E[1 / pdf] over
    # the film's rays is the film's solid angle, which quadrature gives independently.
    cam = _camera()
    rng = np.random.default_rng(24)
    n = 200_000
    xy = jnp.asarray(rng.uniform([0, 0], RESOLUTION, (n, 2)), jnp.float32)
    _, direction, _ = _pinhole_rays(cam, xy)
    pdf_pos, pdf_dir = jax.vmap(cam.pdf_we)(direction)
    assert np.all(np.asarray(pdf_pos) == 1.0)
    solid_angle = np.asarray(1.0 / pdf_dir)
    a = float(cam.tan_half_fov) * cam.aspect
    b = float(cam.tan_half_fov)
    exact = 4.0 * math.asin(a * b / math.sqrt((1 + a * a) * (1 + b * b)))  # a rectangle's
    assert abs(solid_angle.mean() - exact) < 4.5 * solid_angle.std() / math.sqrt(n)
