"""Cameras: pinhole and thin lens, looking at a target, with a shutter interval.

One `Camera` covers both models: `aperture_radius = 0` is the pinhole, a positive
radius is the thin lens focused at `focus_distance`. Rays are generated per sample
from continuous raster coordinates and uniforms, so a render lifts
`generate_ray` with `jax.vmap`.

Raster coordinates: `x` in `[0, width)` to the right, `y` in `[0, height)` downwards,
pixel `(i, j)` covers `[i, i + 1) x [j, j + 1)`; the image center is
`(width / 2, height / 2)`. The camera frame is right-handed: `forward` towards the
target, `right = forward x up`, `up` orthogonalized; on the film plane at unit
distance the image spans `[-tan(fov/2) a, tan(fov/2) a] x [-tan(fov/2), tan(fov/2)]`
with `a = width / height` (the field of view is vertical).

Times: a ray carries a time `t = t_open + u_time (t_close - t_open)`, uniform over the
shutter interval, for motion blur (see `mcrender.scene` for how geometry moves).
"""

import dataclasses
import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from mcrender import warp
from mcrender._typing import Array, Bool, Scalar, Vec2, Vec3
from mcrender.frame import dot, safe_normalize

__all__ = ["FOV_AXES", "Camera", "CameraConnection", "CameraError"]

FOV_AXES = ("x", "y", "diagonal", "smaller", "larger")
"""The image axes a field of view can be given along (`Camera.look_at`'s `fov_axis`)."""


class CameraError(ValueError):
    """An invalid camera configuration (the message names the argument)."""


class Camera(eqx.Module):
    """A look-at camera: a pinhole when `aperture_radius == 0`, else a thin lens.

    Construct with `Camera.look_at`. Fields are arrays (differentiable) except the
    resolution, which fixes array shapes and is static.

    **Fields:**

    - `eye`: the center of projection (the lens center), world space.
    - `forward`, `right`, `up`: the orthonormal camera frame (`right = forward x up`).
    - `tan_half_fov`: `tan(fov / 2)`, the vertical half-extent of the film at unit distance.
    - `aperture_radius`: the lens radius (0 for a pinhole).
    - `focus_distance`: the distance along `forward` of the plane in focus.
    - `t_open`, `t_close`: the shutter interval.
    - `resolution`: `(width, height)` in pixels (static).
    """

    eye: Vec3
    forward: Vec3
    right: Vec3
    up: Vec3
    tan_half_fov: Scalar
    aperture_radius: Scalar
    focus_distance: Scalar
    t_open: Scalar
    t_close: Scalar
    resolution: tuple[int, int] = eqx.field(static=True)

    @classmethod
    def look_at(
        cls,
        eye,
        target,
        up=(0.0, 1.0, 0.0),
        *,
        fov: float = 45.0,
        fov_axis: str = "y",
        resolution: tuple[int, int] = (256, 256),
        aperture_radius: float = 0.0,
        focus_distance: float | None = None,
        shutter: tuple[float, float] = (0.0, 0.0),
    ) -> "Camera":
        """A camera at `eye` looking at `target`, validated on the host.

        **Arguments:**

        - `eye`, `target`: world-space points, distinct.
        - `up`: the approximate up direction, not parallel to `target - eye`.
        - `fov`: the field of view in degrees along `fov_axis`, in (0, 180).
        - `fov_axis`: the image axis `fov` spans (Mitsuba's `fov_axis`): `"y"` (default,
          vertical), `"x"` (horizontal), `"diagonal"`, `"smaller"` or `"larger"` (the
          shorter or longer side of the image: `"x"` when `width < height` for
          `"smaller"`). With `a = width / height` the vertical half-extent is
          `tan(fov_y / 2) = tan(fov / 2) / s`, `s = 1` (y), `a` (x), `sqrt(1 + a^2)`
          (diagonal). The camera keeps the vertical extent, so `with_resolution`
          changes the field of view along any other axis.
        - `resolution`: `(width, height)` in pixels; the aspect ratio is `width / height`.
        - `aperture_radius`: lens radius, `>= 0` (0 gives a pinhole).
        - `focus_distance`: distance of the focal plane along the view direction, `> 0`;
          defaults to `|target - eye|`.
        - `shutter`: `(t_open, t_close)` with `t_open <= t_close`.

        **Returns:**

        A `Camera`. Raises `CameraError` naming the offending argument.
        """
        eye_np = _host_vec3(eye, "eye")
        target_np = _host_vec3(target, "target")
        up_np = _host_vec3(up, "up")
        view = target_np - eye_np
        distance = float(np.linalg.norm(view))
        if distance == 0.0:
            raise CameraError(f"The camera `eye` and `target` coincide at {eye_np.tolist()}.")
        forward = view / distance
        right = np.cross(forward, up_np)
        if np.linalg.norm(right) < 1e-6 * max(np.linalg.norm(up_np), 1e-30):
            raise CameraError(
                f"The camera `up` {up_np.tolist()} is parallel to the view direction "
                f"{forward.tolist()} (or zero); pick an `up` that is not."
            )
        right = right / np.linalg.norm(right)
        true_up = np.cross(right, forward)
        if not (0.0 < fov < 180.0):
            raise CameraError(f"The camera `fov` must lie in (0, 180) degrees, got {fov}.")
        width, height = _check_resolution(resolution)
        tan_half_fov = _vertical_tan_half_fov(fov, fov_axis, width / height)
        if not (aperture_radius >= 0.0 and math.isfinite(aperture_radius)):
            raise CameraError(
                f"The camera `aperture_radius` must be finite and >= 0, got {aperture_radius}."
            )
        focus = distance if focus_distance is None else float(focus_distance)
        if not (focus > 0.0 and math.isfinite(focus)):
            raise CameraError(f"The camera `focus_distance` must be finite and > 0, got {focus}.")
        t_open, t_close = (float(t) for t in shutter)
        if not (math.isfinite(t_open) and math.isfinite(t_close) and t_open <= t_close):
            raise CameraError(
                f"The camera `shutter` must be finite with t_open <= t_close, got {shutter}."
            )
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return cls(
            eye=f32(eye_np),
            forward=f32(forward),
            right=f32(right),
            up=f32(true_up),
            tan_half_fov=f32(tan_half_fov),
            aperture_radius=f32(aperture_radius),
            focus_distance=f32(focus),
            t_open=f32(t_open),
            t_close=f32(t_close),
            resolution=(width, height),
        )

    @property
    def aspect(self) -> float:
        """The aspect ratio `width / height`."""
        return self.resolution[0] / self.resolution[1]

    @property
    def fov(self) -> Scalar:
        """The vertical field of view in degrees, `2 atan(tan_half_fov)`."""
        return jnp.degrees(2.0 * jnp.arctan(self.tan_half_fov))

    def with_resolution(self, width: int, height: int) -> "Camera":
        """The same camera rendering `width x height` pixels (same vertical fov)."""
        resolution = _check_resolution((width, height))
        return dataclasses.replace(self, resolution=resolution)

    def film_direction(self, pixel_xy: Vec2) -> Vec3:
        """The (unnormalized) direction through raster point `pixel_xy`, forward component 1.

        `d = forward + s_x right + s_y up` with
        `s_x = (2 x / width - 1) tan(fov/2) a` and `s_y = (1 - 2 y / height) tan(fov/2)`.
        """
        width, height = self.resolution
        sx = (2.0 * pixel_xy[0] / width - 1.0) * self.tan_half_fov * self.aspect
        sy = (1.0 - 2.0 * pixel_xy[1] / height) * self.tan_half_fov
        return self.forward + sx * self.right + sy * self.up

    def generate_ray(
        self,
        pixel_xy: Vec2,
        u_lens: Vec2 | None = None,
        u_time: Scalar | None = None,
    ) -> tuple[Vec3, Vec3, Scalar]:
        """The primary ray through the continuous raster point `pixel_xy` (one sample).

        Pinhole: origin `eye`, direction `normalize(film_direction(pixel_xy))`.
        Thin lens: the point in focus is `p_f = eye + focus_distance d` (`d` has unit
        forward component, so `p_f` lies on the focal plane), the lens point is
        `p_l = eye + r (l_x right + l_y up)` with `l = square_to_uniform_disk_concentric(u_lens)`
        (uniform on the lens disk, area pdf `1 / (pi r^2)`), and the ray is `p_l -> p_f`.
        Every ray through one raster point meets the focal plane at the same `p_f`.

        **Arguments:**

        - `pixel_xy`: raster coordinates, e.g. `(i + u_film[0], j + u_film[1])` for
          pixel `(i, j)` with film jitter `u_film` in [0, 1)^2.
        - `u_lens`: two uniforms for the lens point (ignored when the aperture is 0;
          `None` means the lens center).
        - `u_time`: one uniform for the time in the shutter interval (`None`: `t_open`).

        **Returns:**

        `(origin, direction, time)`: world-space origin, unit direction, and
        `t = t_open + u_time (t_close - t_open)`.
        """
        pixel_xy = jnp.asarray(pixel_xy, jnp.float32)
        d = self.film_direction(pixel_xy)
        if u_lens is None:
            origin = self.eye
            direction = safe_normalize(d)
        else:
            lens = warp.square_to_uniform_disk_concentric(jnp.asarray(u_lens, jnp.float32))
            offset = self.aperture_radius * (lens[0] * self.right + lens[1] * self.up)
            origin = self.eye + offset
            focus_point = self.eye + self.focus_distance * d
            direction = safe_normalize(focus_point - origin)
        if u_time is None:
            time = self.t_open
        else:
            time = self.t_open + jnp.asarray(u_time, jnp.float32) * (self.t_close - self.t_open)
        return origin, direction, time

    def project(self, point: Vec3) -> tuple[Vec2, Bool[Array, ""]]:
        """The raster position of a world point seen through the lens center (pinhole).

        The inverse of `film_direction`: `x = width (1 + s_x / (tan(fov/2) a)) / 2`,
        `y = height (1 - s_y / tan(fov/2)) / 2` with `s = (q.right, q.up) / q.forward`,
        `q = point - eye`. For a thin lens this is the raster point whose focal-plane
        point lies on the chief ray (through the lens center).

        **Arguments:**

        - `point`: a world-space point.

        **Returns:**

        `(pixel_xy, visible)`: raster coordinates, and whether the point lies in front
        of the camera and inside the image.
        """
        width, height = self.resolution
        q = point - self.eye
        z = dot(q, self.forward)
        safe_z = jnp.where(z > 0, z, 1.0)
        sx = dot(q, self.right) / safe_z
        sy = dot(q, self.up) / safe_z
        x = 0.5 * width * (1.0 + sx / (self.tan_half_fov * self.aspect))
        y = 0.5 * height * (1.0 - sy / self.tan_half_fov)
        visible = (z > 0) & (x >= 0) & (x < width) & (y >= 0) & (y < height)
        return jnp.stack([x, y]), visible

    def lens_area(self) -> Scalar:
        """`A_lens = pi r^2` of the thin lens; 1 for a pinhole (a positional delta)."""
        return jnp.where(self.aperture_radius > 0, jnp.pi * self.aperture_radius**2, 1.0)

    def raster_of_ray(self, lens_point: Vec3, direction: Vec3) -> tuple[Vec2, Bool[Array, ""]]:
        """The raster position from which `generate_ray` makes the ray `lens_point + t direction`.

        Every ray through one raster point meets the focal plane at the same point
        `q` (thin lens; a pinhole's rays all start at the eye): `q` is where the ray
        crosses the plane at `focus_distance` along `forward`, and the raster position is
        `q` projected through the lens center (`project`). For a pinhole the focal plane
        can be any: this is `project(eye + direction)`.

        **Returns:** `(pixel_xy, in_front)`: raster coordinates (anywhere on the film's
        plane, possibly off the image) and whether the ray goes forward.
        """
        along = dot(direction, self.forward)
        in_front = along > 0
        t = self.focus_distance / jnp.where(in_front, along, 1.0)
        q = lens_point + t * direction
        width, height = self.resolution
        rel = q - self.eye
        z = jnp.where(in_front, dot(rel, self.forward), 1.0)
        sx = dot(rel, self.right) / z
        sy = dot(rel, self.up) / z
        x = 0.5 * width * (1.0 + sx / (self.tan_half_fov * self.aspect))
        y = 0.5 * height * (1.0 - sy / self.tan_half_fov)
        return jnp.stack([x, y]), in_front

    def on_film(self, pixel_xy: Vec2, margin: float = 0.0) -> Bool[Array, ""]:
        """Whether a raster position lies on the image, widened by `margin` pixels per side."""
        width, height = self.resolution
        x, y = pixel_xy[0], pixel_xy[1]
        return (x >= -margin) & (x < width + margin) & (y >= -margin) & (y < height + margin)

    def we(self, direction: Vec3) -> Scalar:
        r"""The importance `W_e(x_lens, ω) = 1 / (A A_lens cos^4 θ)` of a ray leaving the lens.

        `A = film_area()`, `A_lens = lens_area()` and `cos θ = ω . forward`; 0 behind the
        camera. Normalized over the film and the lens, `∫_lens ∫_film W_e cos θ dω dA = 1`
        (for a pinhole, the lens integral is the delta's): the density of
        `generate_ray`'s rays for a uniform raster point and lens point, divided by
        `cos θ`. A pixel's importance is `num_pixels h_q(p) W_e` (`mcrender.film`). Whether
        the ray reaches the film is the caller's test (`raster_of_ray`, `on_film`).
        """
        cos = dot(direction, self.forward)
        safe_cos = jnp.where(cos > 0, cos, 1.0)
        return jnp.where(cos > 0, 1.0 / (self.film_area() * self.lens_area() * safe_cos**4), 0.0)

    def pdf_we(self, direction: Vec3) -> tuple[Scalar, Scalar]:
        """`(pdf_pos, pdf_dir)` of `generate_ray` making a ray along `direction`.

        The lens point's area density `1 / A_lens` (1 for a pinhole's delta) and the
        direction's solid-angle density `1 / (A cos^3 θ)` for a uniform raster position
        (0 behind the camera). Callers check that the ray reaches the film.
        """
        cos = dot(direction, self.forward)
        safe_cos = jnp.where(cos > 0, cos, 1.0)
        pdf_dir = jnp.where(cos > 0, 1.0 / (self.film_area() * safe_cos**3), 0.0)
        return 1.0 / self.lens_area(), pdf_dir

    def sample_wi(self, ref_point: Vec3, u: Vec2, margin: float = 0.0) -> "CameraConnection":
        r"""A point on the lens seen from a scene point: the camera end of a connection.

        The lens point `x_l` is uniform on the lens disk (`square_to_uniform_disk_concentric`,
        the warp `generate_ray` uses; the eye itself for a pinhole), with area density
        `1 / A_lens`, converted to solid angle at `ref_point`: `pdf = d^2 / (A_lens cos θ_l)`
        (`cos θ_l = ω . forward` at the lens). With `W_e = we(ω)`, the estimator of the
        camera end of a path is `W_e / pdf = 1 / (A cos^3 θ d^2)` (times the scene end's
        throughput and scattering, and the visibility of the segment).

        **Arguments:**

        - `ref_point`: the scene point.
        - `u`: two uniforms for the lens point (ignored for a pinhole).
        - `margin`: raster positions up to `margin` pixels off the image still count (the
          pixel filter's radius: a splat there reaches pixels on the image).

        **Returns:**

        A `CameraConnection`; `importance = 0` and `pdf = 0` when the point is behind the
        camera or its raster position is off the (widened) film.
        """
        lens = warp.square_to_uniform_disk_concentric(jnp.asarray(u, jnp.float32))
        lens_point = self.eye + self.aperture_radius * (lens[0] * self.right + lens[1] * self.up)
        to_ref = ref_point - lens_point
        d2 = dot(to_ref, to_ref)
        distance = jnp.sqrt(jnp.where(d2 > 0, d2, 1.0))
        omega = to_ref / distance  # leaving the lens
        raster, in_front = self.raster_of_ray(lens_point, omega)
        cos = dot(omega, self.forward)
        ok = (d2 > 0) & in_front & (cos > 0) & self.on_film(raster, margin)
        pdf = d2 / (self.lens_area() * jnp.where(ok, cos, 1.0))
        return CameraConnection(
            raster=raster,
            importance=jnp.where(ok, self.we(omega), 0.0),
            pdf=jnp.where(ok, pdf, 0.0),
            direction=-omega,
            distance=distance,
            point=lens_point,
            normal=self.forward,
        )

    def film_area(self) -> Scalar:
        """The area of the image rectangle on the plane at unit distance: `4 tan^2(fov/2) a`."""
        return 4.0 * self.tan_half_fov**2 * self.aspect

    def importance(self, direction: Vec3) -> Scalar:
        """The pinhole importance `W_e(w) = 1 / (A cos^4 theta)` inside the image, else 0.

        `A = film_area()` and `cos theta = w . forward`. Normalized over the whole image:
        `int W_e(w) cos theta dw = 1` over the directions that land on the film, so a
        pixel's importance is `width * height * W_e` inside that pixel (pbrt's `We`).
        The density of `generate_ray` directions for a uniform raster point is
        `p(w) = 1 / (A cos^3 theta)` (solid angle).

        **Arguments:**

        - `direction`: a unit world direction leaving the eye.

        **Returns:**

        `W_e` in 1/(m^2 sr) per unit film area (0 outside the image or behind the camera).
        """
        cos = dot(direction, self.forward)
        _, visible = self.project(self.eye + direction)
        safe_cos = jnp.where(cos > 0, cos, 1.0)
        return jnp.where(visible & (cos > 0), 1.0 / (self.film_area() * safe_cos**4), 0.0)


class CameraConnection(eqx.Module):
    """The camera end of a connection from a scene point (`Camera.sample_wi`).

    **Fields:**

    - `raster`: the raster position the connection lands on.
    - `importance`: `W_e` of the ray from the lens point towards the scene point (0 when
      the connection fails: behind the camera, off the film).
    - `pdf`: the solid-angle density of the lens point seen from the scene point (0 on
      failure).
    - `direction`: the unit direction from the scene point towards the lens point.
    - `distance`: the distance between them.
    - `point`: the lens point.
    - `normal`: the lens's normal, the camera's `forward`.
    """

    raster: Vec2
    importance: Scalar
    pdf: Scalar
    direction: Vec3
    distance: Scalar
    point: Vec3
    normal: Vec3


def _vertical_tan_half_fov(fov: float, fov_axis: str, aspect: float) -> float:
    """`tan(fov_y / 2)` of a field of view `fov` (degrees) along `fov_axis` (`look_at`)."""
    if fov_axis == "smaller":
        fov_axis = "x" if aspect < 1.0 else "y"
    elif fov_axis == "larger":
        fov_axis = "y" if aspect < 1.0 else "x"
    extent = {"y": 1.0, "x": aspect, "diagonal": math.sqrt(1.0 + aspect * aspect)}.get(fov_axis)
    if extent is None:
        raise CameraError(
            f"The camera `fov_axis` must be one of {', '.join(map(repr, FOV_AXES))}, "
            f"got {fov_axis!r}."
        )
    return math.tan(math.radians(fov) / 2.0) / extent


def _host_vec3(x, name: str) -> np.ndarray:
    """A finite float64 3-vector on the host, or `CameraError` naming the argument."""
    v = np.asarray(x, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise CameraError(f"The camera `{name}` must be a finite 3-vector, got {x!r}.")
    return v


def _check_resolution(resolution) -> tuple[int, int]:
    """`(width, height)` as positive Python ints, or `CameraError`."""
    try:
        width, height = (int(r) for r in resolution)
    except (TypeError, ValueError):
        raise CameraError(
            f"The camera `resolution` must be (width, height), got {resolution!r}."
        ) from None
    if width < 1 or height < 1 or (width, height) != tuple(resolution):
        raise CameraError(
            f"The camera `resolution` must be two positive integers, got {resolution!r}."
        )
    return width, height
