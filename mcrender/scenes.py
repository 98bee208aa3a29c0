"""Built-in scenes: the Cornell box, an ambient-occlusion study, a furnace box, a large mesh.

## The Cornell box (`cornell_box`)

**Geometry** is the measured data of the Cornell University Program of Computer
Graphics, "Cornell Box Data" (https://www.graphics.cornell.edu/online/box/data.html):
the vertex lists of the floor, ceiling, back, right and left walls, the short and
tall blocks and the light, in millimetres, converted here to **metres** (x 1/1000).
The quads are split into two triangles each and wound so that the walls face the
inside of the room, the block faces face outwards and the light faces down. The
box is closed except for its front (z = 0); the blocks have no bottom faces. The
published light lies in the ceiling plane (y = 548.8 mm); it is lowered to
y = 548.7 mm (0.1 mm) so it does not coincide with the ceiling. Its published
extent 213..343 mm (x) by 227..332 mm (z) is kept: area 130 x 105 mm^2 = 0.01365 m^2.

**Camera** as published: position (278, 273, -800) mm, direction +z, up +y, focal
length 35 mm, film 25 mm x 25 mm, hence the vertical field of view
`2 atan(12.5 / 35) = 39.3077 deg` and a square image. With `right = forward x up`
the world +x axis points to the image's left, so the red wall (x ~ 555 mm) appears on
the left, as in the photographs. (The ray through the image center passes 13 mm inside
the tall block's front-left corner and hits the tall block, not the back wall.)

**Reflectances and emission.** The published data are spectral (reflectances every
4 nm, 400..700 nm; the light's emission 0, 8, 15.6, 18.4 at 400, 500, 600, 700 nm in
relative units). We use the RGB approximations that have become standard in the
rendering literature, from Benedikt Bitterli's "Rendering Resources" Cornell box
(2016, also in Morgan McGuire's Computer Graphics Archive and the pbrt-v4 test
scenes): white (0.725, 0.71, 0.68), red (0.63, 0.065, 0.05), green (0.14, 0.45, 0.091),
and the light's radiance (17, 12, 4) in relative units (W m^-2 sr^-1 if you like).
They approximate the spectra integrated against the sRGB color matching functions
(linear sRGB); they are not an exact conversion of the measured tables.

## Others

- `caustic`: a glass sphere on a diffuse floor under a small light.
- `cornell_spheres`: the box without its blocks, holding a mirror sphere and a glass
  sphere (caustics: the scene light tracing, BDPT and photon mapping are studied on).
- `ao_scene`: a ground plane with two boxes and a sphere under a unit sky.
- `furnace_box`: a closed cube, every face diffuse with albedo `rho` and emitting
  `L_e`, normals inward; the radiance everywhere inside is `L_e / (1 - rho)`.
- `large_mesh`: a >= 100k-triangle displaced sphere (`make_displaced_sphere`) on a
  ground plane under a quad light, for benchmarks.
"""

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from mcrender.bsdf import AbstractBSDF, Lambert
from mcrender.camera import Camera
from mcrender.emitters import ConstantSky, PointLights
from mcrender.geometry.meshes import geodesic_sphere, make_displaced_sphere
from mcrender.scene import Mesh, Scene

__all__ = [
    "CORNELL_BOX_DATA_MM",
    "CORNELL_CAMERA_FOV",
    "CORNELL_LIGHT_RADIANCE",
    "CORNELL_SPHERES",
    "ao_scene",
    "cornell_box",
    "cornell_light_free_pixels",
    "cornell_spheres",
    "caustic",
    "furnace_box",
    "large_mesh",
]

CORNELL_BOX_DATA_MM: dict[str, tuple[tuple[tuple[float, float, float], ...], ...]] = {
    "floor": (((552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)),),
    "ceiling": (
        ((556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)),
    ),
    "back_wall": (
        ((549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)),
    ),
    "right_wall": (((0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)),),
    "left_wall": (
        ((552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)),
    ),
    "short_block": (
        ((130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)),
        ((290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)),
        ((130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)),
        ((82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)),
        ((240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)),
    ),
    "tall_block": (
        (
            (423.0, 330.0, 247.0),
            (265.0, 330.0, 296.0),
            (314.0, 330.0, 456.0),
            (472.0, 330.0, 406.0),
        ),
        ((423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)),
        ((472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)),
        ((314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)),
        ((265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)),
    ),
    "light": (
        (
            (343.0, 548.8, 227.0),
            (343.0, 548.8, 332.0),
            (213.0, 548.8, 332.0),
            (213.0, 548.8, 227.0),
        ),
    ),
}
"""The published Cornell box quads in millimetres (each quad's corners in order)."""

CORNELL_LIGHT_Y_MM = 548.7
"""The light's height: 0.1 mm below the published (ceiling) plane y = 548.8 mm."""

CORNELL_CAMERA_FOV = math.degrees(2.0 * math.atan(12.5 / 35.0))
"""Vertical field of view of the published camera: 25 mm film, 35 mm focal length."""

CORNELL_LIGHT_RADIANCE = (17.0, 12.0, 4.0)
"""The light's RGB radiance (relative units; see the module docstring)."""

CORNELL_REFLECTANCE = {
    "white": (0.725, 0.71, 0.68),
    "red": (0.63, 0.065, 0.05),
    "green": (0.14, 0.45, 0.091),
}
"""RGB reflectances of the white, red (left) and green (right) surfaces."""


def _quads_to_mesh(quads, facing) -> tuple[np.ndarray, np.ndarray]:
    """Split quads into triangles `(0, 1, 2), (0, 2, 3)`, wound so `facing(centroid, n) > 0`.

    **Arguments:**

    - `quads`: `(Q, 4, 3)` corners in order.
    - `facing`: `f(centroid, normal) -> float`, positive for the wanted orientation.

    **Returns:** `(vertices, faces)` with 4 vertices and 2 faces per quad.
    """
    quads = np.asarray(quads, np.float64)
    faces = []
    for q, quad in enumerate(quads):
        normal = np.cross(quad[1] - quad[0], quad[2] - quad[0])
        base = 4 * q
        if facing(quad.mean(axis=0), normal) > 0:
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
        else:
            faces += [[base, base + 2, base + 1], [base, base + 3, base + 2]]
    return quads.reshape(-1, 3), np.asarray(faces, np.int64)


def cornell_box(
    resolution: tuple[int, int] = (256, 256),
    *,
    light_radiance=CORNELL_LIGHT_RADIANCE,
    short_block: AbstractBSDF | None = None,
    tall_block: AbstractBSDF | None = None,
    emitters: Sequence[PointLights | ConstantSky] = (),
    extra_meshes: Sequence[Mesh] = (),
    blocks: bool = True,
) -> Scene:
    """The Cornell box from the published measured data, in metres (module docstring).

    Materials, in order of first appearance (`scene.materials.names` holds the name of
    the first mesh using each): 0 `"floor"` white (floor, ceiling, back wall, blocks),
    1 `"right_wall"` green, 2 `"left_wall"` red, then `"short_block"` and
    `"tall_block"` where given their own BSDF, then `"light"` (black Lambert, emitting
    `light_radiance`). Look ids up by name: `scene.materials.names.index("light")`.

    **Arguments:**

    - `resolution`: the image size `(width, height)`; the published film is square.
    - `light_radiance`: the light's RGB radiance.
    - `short_block`, `tall_block`: BSDFs for the blocks (default: the white Lambert),
      e.g. a `Phong` tall block for material fitting.
    - `emitters`: extra point lights or a sky (the box is open towards the camera).
    - `extra_meshes`: more `Mesh`es in the box (metres), e.g. a Phong sphere; their
      materials come after the blocks' (before the light's).
    - `blocks`: `False` leaves the two blocks out (an empty box: 22 triangles).

    **Returns:**

    A `Scene` with 32 triangles (16 quads) and the published camera.
    """
    mm = 1e-3
    room_center = np.array([278.0, 274.4, 279.6])
    inward = lambda c, n: float(np.dot(n, room_center - c))  # noqa: E731
    white, red, green = (Lambert(np.asarray(CORNELL_REFLECTANCE[k])) for k in CORNELL_REFLECTANCE)
    meshes = []
    for part, material in (
        ("floor", white),
        ("ceiling", white),
        ("back_wall", white),
        ("right_wall", green),
        ("left_wall", red),
    ):
        v, f = _quads_to_mesh(CORNELL_BOX_DATA_MM[part], inward)
        meshes.append(Mesh(v * mm, f, material=material, name=part))
    for part, material in (("short_block", short_block), ("tall_block", tall_block))[: 2 * blocks]:
        quads = np.asarray(CORNELL_BOX_DATA_MM[part])
        center = quads.reshape(-1, 3).mean(axis=0)
        v, f = _quads_to_mesh(quads, lambda c, n, center=center: float(np.dot(n, c - center)))
        meshes.append(Mesh(v * mm, f, material=white if material is None else material, name=part))
    meshes.extend(extra_meshes)
    light = np.asarray(CORNELL_BOX_DATA_MM["light"])
    light[..., 1] = CORNELL_LIGHT_Y_MM
    v, f = _quads_to_mesh(light, lambda c, n: -n[1])
    meshes.append(Mesh(v * mm, f, material=Lambert(0.0), emission=light_radiance, name="light"))
    camera = Camera.look_at(
        eye=(0.278, 0.273, -0.800),
        target=(0.278, 0.273, 0.0),
        up=(0.0, 1.0, 0.0),
        fov=CORNELL_CAMERA_FOV,
        resolution=resolution,
    )
    return Scene.from_meshes(meshes, emitters=emitters, camera=camera, name="cornell_box()")


CORNELL_SPHERES = {"mirror": ((0.39, 0.1, 0.37), 0.1), "glass": ((0.17, 0.1, 0.2), 0.1)}
"""Center (metres) and radius of the mirror and the glass sphere of `cornell_spheres`."""


def cornell_spheres(
    resolution: tuple[int, int] = (256, 256), *, subdivisions: int = 6, eta: float = 1.5
) -> Scene:
    """The Cornell box without its blocks, holding a mirror sphere and a glass sphere.

    The classic scene of caustics (Jensen's photon-mapping box): the mirror sphere
    (reflectance 1) stands at the back left, the glass sphere (`Dielectric(eta)`) at the
    front right, both resting on the floor (`CORNELL_SPHERES`), and the glass focuses
    the light into a caustic on the floor beside it. The spheres are flat-shaded
    geodesic spheres of `20 subdivisions²` triangles each (720 for the default 6).
    Materials: those of `cornell_box`, then `"mirror_sphere"` and `"glass_sphere"`, then
    the light.
    """
    from mcrender.bsdf import Dielectric, Mirror

    unit_v, unit_f = geodesic_sphere(subdivisions)
    spheres = []
    for name, material in (("mirror", Mirror(1.0)), ("glass", Dielectric(eta))):
        center, radius = CORNELL_SPHERES[name]
        spheres.append(
            Mesh(unit_v * radius + np.asarray(center), unit_f, material, name=f"{name}_sphere")
        )
    scene = cornell_box(resolution, extra_meshes=spheres, blocks=False)
    return dataclasses.replace(scene, source="cornell_spheres()")


def caustic(resolution: tuple[int, int] = (256, 192), *, subdivisions: int = 8) -> Scene:
    """A glass sphere on a diffuse floor under a small light: the caustic study scene.

    A white floor (`Lambert(0.8)`, 4 m x 4 m at `y = 0`) and back wall (`z = 1`), a glass
    sphere (`Dielectric(1.5)`, radius 0.25 m, resting on the floor at the origin; a flat
    geodesic sphere of `20 subdivisions²` triangles) and a 0.1 m x 0.1 m light of
    radiance 200 facing down from `(0.6, 0.9, 0)`: the sphere focuses it into a bright
    caustic on the floor to its left. Light paths find that caustic easily (light ->
    glass -> floor, then a connection to the camera); camera paths only when a BSDF
    sample from the floor happens to pass through the sphere onto the small light.
    """
    from mcrender.bsdf import Dielectric

    white = Lambert(0.8)
    floor = np.array([[-2, 0, -2], [2, 0, -2], [2, 0, 1], [-2, 0, 1]], float)
    wall = np.array([[-2, 0, 1], [2, 0, 1], [2, 2, 1], [-2, 2, 1]], float)
    quad = np.array([[0, 2, 1], [0, 3, 2]])
    unit_v, unit_f = geodesic_sphere(subdivisions)
    light = np.array([[0.55, 0.9, -0.05], [0.65, 0.9, -0.05], [0.65, 0.9, 0.05], [0.55, 0.9, 0.05]])
    meshes = [
        Mesh(floor, quad, white, name="floor"),
        Mesh(wall, quad, white, name="wall"),
        Mesh(unit_v * 0.25 + np.array([0.0, 0.25, 0.0]), unit_f, Dielectric(1.5), name="glass"),
        Mesh(light, np.array([[0, 1, 2], [0, 2, 3]]), Lambert(0.0), emission=200.0, name="light"),
    ]
    camera = Camera.look_at((0.0, 0.9, -2.2), (0.0, 0.2, 0.0), fov=35.0, resolution=resolution)
    return Scene.from_meshes(meshes, camera=camera, name="caustic()")


def cornell_light_free_pixels(camera: Camera) -> np.ndarray:
    """`(H, W)` True for the pixels whose footprint cannot contain the Cornell light.

    The light quad's corners are projected through `camera`, and the enclosing pixel
    rectangle, grown by one pixel, is excluded: error studies leave out the pixels that
    see the emitter directly, whose noise is the same for every estimator.
    """
    corners = np.asarray(CORNELL_BOX_DATA_MM["light"][0]) * 1e-3
    xy = np.array([np.asarray(camera.project(np.asarray(c, np.float32))[0]) for c in corners])
    width, height = camera.resolution
    lo = np.maximum(np.floor(xy.min(axis=0)).astype(int) - 1, 0)
    hi = np.ceil(xy.max(axis=0)).astype(int) + 1
    mask = np.ones((height, width), bool)
    mask[lo[1] : hi[1], lo[0] : hi[0]] = False
    return mask


def _box(lo, hi, *, bottom: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box `[lo, hi]` as 12 outward-wound triangles (10 without `bottom`)."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    corners = np.array([[(hi if (k >> a) & 1 else lo)[a] for a in range(3)] for k in range(8)])
    center = 0.5 * (lo + hi)
    quads = []
    for axis in range(3):
        for side in (0, 1):
            if axis == 1 and side == 0 and not bottom:
                continue
            ids = [k for k in range(8) if ((k >> axis) & 1) == side]
            a, b = [x for x in range(3) if x != axis]
            # Order the 4 corners of the face cyclically in the (a, b) plane.
            cyc = sorted(
                ids, key=lambda k: math.atan2(corners[k, b] - center[b], corners[k, a] - center[a])
            )
            quads.append(corners[cyc])
    return _quads_to_mesh(quads, lambda c, n: float(np.dot(n, c - center)))


def _ground(half_size: float, y: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A square of side `2 half_size` in the plane `y`, facing `+y`."""
    s = half_size
    quad = [[(-s, y, -s), (s, y, -s), (s, y, s), (-s, y, s)]]
    return _quads_to_mesh(quad, lambda c, n: n[1])


def ao_scene(resolution: tuple[int, int] = (256, 192)) -> Scene:
    """A ground plane with two boxes and a sphere, under a constant unit sky, for AO.

    The plane `y = 0` spans `[-5, 5]^2`; a unit cube at the origin, a tall box
    `[1.2, 1.8] x [0, 2] x [-0.8, -0.2]`, and a sphere of radius 0.6 at
    `(-1.4, 0.6, 0.4)` (a 1280-triangle geodesic sphere) resting on the plane; the boxes
    have no bottom faces (they would coincide with the plane). Every surface is
    `Lambert(0.5)`; the sky's radiance is 1.

    **Returns:** a `Scene` (1302 triangles) with a camera looking down at the objects.
    """
    gray = Lambert(0.5)
    sphere_v, sphere_f = geodesic_sphere(8)
    meshes = [
        Mesh(*_ground(5.0), material=gray, name="ground"),
        Mesh(*_box((-0.5, 0.0, -0.5), (0.5, 1.0, 0.5), bottom=False), material=gray, name="cube"),
        Mesh(*_box((1.2, 0.0, -0.8), (1.8, 2.0, -0.2), bottom=False), material=gray, name="pillar"),
        Mesh(
            0.6 * sphere_v + np.array([-1.4, 0.6, 0.4]),
            sphere_f,
            material=gray,
            normals=sphere_v,
            name="sphere",
        ),
    ]
    camera = Camera.look_at(
        eye=(0.0, 3.0, 5.0), target=(0.0, 0.4, 0.0), fov=45.0, resolution=resolution
    )
    return Scene.from_meshes(meshes, emitters=[ConstantSky(1.0)], camera=camera, name="ao_scene()")


def furnace_box(
    albedo=0.5,
    emission=1.0,
    *,
    half_size: float = 1.0,
    resolution: tuple[int, int] = (32, 32),
) -> Scene:
    """A closed cube whose six faces are diffuse (albedo `rho`) and emit `L_e`, facing in.

    The rendering equation's solution is constant: `L = L_e + rho L`, so
    `L = L_e / (1 - rho)` everywhere inside (for `rho < 1`), the white-furnace test.

    **Arguments:**

    - `albedo`: `rho` in [0, 1], scalar or RGB.
    - `emission`: `L_e >= 0`, scalar or RGB.
    - `half_size`: the cube is `[-h, h]^3`.
    - `resolution`: of the camera at the center, looking `+z` with a 90 degree fov.

    **Returns:** a `Scene` with 12 triangles, all of one emitting material.
    """
    v, f = _box((-half_size,) * 3, (half_size,) * 3)
    f = f[:, ::-1].copy()  # outward -> inward
    camera = Camera.look_at(
        eye=(0.0, 0.0, 0.0), target=(0.0, 0.0, 1.0), fov=90.0, resolution=resolution
    )
    mesh = Mesh(v, f, material=Lambert(albedo), emission=emission, name="furnace")
    return Scene.from_meshes([mesh], camera=camera, name="furnace_box()")


def large_mesh(subdivisions: int = 72, resolution: tuple[int, int] = (320, 240)) -> Scene:
    """A bumpy sphere of `20 subdivisions^2` triangles (103,680 by default) for benchmarks.

    `make_displaced_sphere(subdivisions)` (radius about 1, smooth shading normals)
    centered at `(0, 1.2, 0)` above the ground `y = 0` (`[-6, 6]^2`), lit by a
    1 x 1 quad light of radiance 10 at height 4.

    **Returns:** a `Scene` with `20 subdivisions^2 + 4` triangles.
    """
    sphere_v, sphere_f = make_displaced_sphere(subdivisions)
    sphere_v = sphere_v.astype(np.float64)
    normals = np.zeros_like(sphere_v)
    c = np.cross(
        sphere_v[sphere_f[:, 1]] - sphere_v[sphere_f[:, 0]],
        sphere_v[sphere_f[:, 2]] - sphere_v[sphere_f[:, 0]],
    )
    for k in range(3):
        np.add.at(normals, sphere_f[:, k], c)
    light_quad = [[(-0.5, 4.0, -0.5), (0.5, 4.0, -0.5), (0.5, 4.0, 0.5), (-0.5, 4.0, 0.5)]]
    light_v, light_f = _quads_to_mesh(light_quad, lambda c, n: -n[1])
    meshes = [
        Mesh(*_ground(6.0), material=Lambert(0.5), name="ground"),
        Mesh(
            sphere_v + np.array([0.0, 1.2, 0.0]),
            sphere_f,
            material=Lambert(0.6),
            normals=normals,
            name="displaced_sphere",
        ),
        Mesh(light_v, light_f, material=Lambert(0.0), emission=10.0, name="light"),
    ]
    camera = Camera.look_at(
        eye=(0.0, 1.8, 5.0), target=(0.0, 1.0, 0.0), fov=40.0, resolution=resolution
    )
    return Scene.from_meshes(meshes, camera=camera, name="large_mesh()")
