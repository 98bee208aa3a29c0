r"""Mitsuba 3 scene files (XML): the subset mcrender renders, each element mapped exactly.

`read_mitsuba_xml(path, ...)` reads a scene written for Mitsuba 3 (or 0.6, upgraded
as Mitsuba 3 does) and returns the fields of a `Scene` together with the file's
`RenderSettings`; `mcrender.scene.load("scene.xml", with_settings=True)` calls it.
The syntax (`<default>`, `$name`, `<include>`, `<path>`, `id`/`<ref>`, `<alias>`):
`mcrender.io.mitsuba_document`. An element or property outside this subset is an
error naming it, its line and its file (`MitsubaXMLError`), never a silent
approximation; the approximations and ignored settings documented below are warned
about (`UserWarning`, naming the element, line and file).

**Shapes** (every shape takes `to_world` and `flip_normals`; the shape's `<bsdf>` or
`<ref>`, or Mitsuba's default without one: a one-sided `diffuse` of reflectance 0.5,
0 for a shape with an emitter; an `area` emitter):

- `obj`, `ply` (`filename`, `face_normals`): the file's triangles (through trimesh;
  its materials are ignored, as Mitsuba ignores them). Shading normals: none with
  `face_normals=true`, else the file's vertex normals, else the angle-weighted vertex
  normals Mitsuba computes (`tessellation.angle_weighted_normals`).
- `rectangle`, `cube`: exact (2 and 12 triangles).
- `disk`, `sphere` (`center`, `radius`): tessellated (`tessellation`): a fan of
  `disk_segments` triangles (default 128) and an icosphere of `sphere_subdivisions`
  (default 4: 5,120 triangles, within 0.06 % of the radius, exact shading normals),
  both of the shape's exact area. Mitsuba intersects them analytically.
- Transforms: `translate`, `rotate` (axis, degrees, counterclockwise), `scale`,
  `matrix` (16 or 9 numbers, row-major), `lookat`, each left-multiplied onto the
  ones before it (Mitsuba's order: the first listed acts first). Normals transform by
  the inverse transpose; a mirroring transform reverses the winding, so the front
  side stays the side the transformed normal points to. Mitsuba 3.9 does the same for
  `rectangle`, `disk`, `cube` and meshes with vertex normals in their file (it turns a
  mirrored `sphere` inside out), but flips the front side of a mirrored `obj`/`ply`
  without them (its later versions do not): warned. `flip_normals` swaps the sides.
  Non-uniform scales of a `disk` or `sphere` are refused, as Mitsuba refuses them.

**BSDFs**. Mitsuba's opaque BSDFs are one-sided (black from behind) unless wrapped in
`twosided`; the mapping keeps that (`MaterialTable.two_sided`):

- `diffuse` (`reflectance`) -> `Lambert`.
- `conductor` -> `Mirror(specular_reflectance)` when it is Mitsuba's ideal mirror
  (`material="none"`, the default, with no `eta`/`k`). A named `material` (Au, Cu, ...)
  or explicit `eta`/`k` describe Fresnel reflectance that varies with the angle, which
  `Mirror` cannot represent: refused, unless `approximate_conductors=True` (explicit
  `eta`/`k` only), which uses the normal-incidence reflectance
  `R0 = ((eta - 1)^2 + k^2) / ((eta + 1)^2 + k^2)` times `specular_reflectance` and warns.
- `dielectric` (`int_ior`, `ext_ior`: numbers or Mitsuba's named media, defaults
  `bk7`/`air`) -> `Dielectric(int_ior / ext_ior)`. Exact: a smooth interface depends
  on the indices only through their ratio (Snell's law, Fresnel, and the radiance
  scaling `1 / eta_rel^2`), which is all Mitsuba's `dielectric` uses too; `Dielectric`
  calls the exterior's index 1, so `ext_ior != 1` only rescales `eta`.
  `specular_reflectance`/`specular_transmittance` must be 1.
- `twosided` with one nested BSDF -> that BSDF, two-sided (two different BSDFs, or a
  dielectric inside, are refused).
- `phong` (Mitsuba 0.6's, `diffuse_reflectance` 0.5, `specular_reflectance` 0.2,
  `exponent` 30) -> `ModifiedPhong(kd, ks, exponent)`: the same formula
  `kd / pi + ks (n + 2) / (2 pi) cos^n alpha` (Lafortune & Willems). Mitsuba 0.6
  rescales `kd + ks > 1`; mcrender refuses it. No other Mitsuba BSDF equals an
  mcrender model: `roughconductor`, `roughdielectric`, `plastic`, `roughplastic`,
  `principled`, ... are refused (`BlinnPhong` is not Mitsuba's microfacet Blinn).

**Emitters**: `area` (`radiance`, in a shape; one-sided, on the side of the geometric
normal, where Mitsuba tests the shading normal: the same for flat-shaded emitters),
`point` (`intensity` in W/sr, `position` or `to_world`) -> `PointLights`, `constant`
(`radiance`) -> `ConstantSky`. Others (`envmap`, `directional`, `spot`, ...) are
refused.

**Sensor** `perspective` (the first sensor; others are ignored with a warning) and
`thinlens` (`aperture_radius`, `focus_distance`): `to_world` (a rigid motion, possibly
mirrored, times a uniform scale; film `+x` is `-to_world x`, image up is `to_world y`,
the view direction `to_world z`, as in Mitsuba), `fov` + `fov_axis` (default `x`) or
`focal_length` (35 mm equivalent, default `50mm`: a diagonal field of view
`2 atan(43.27 / (2 f))`), `shutter_open`/`shutter_close`. `near_clip`/`far_clip` are
ignored (mcrender has no clipping planes, so geometry that Mitsuba would clip away is
rendered); values other than Mitsuba's defaults (0.01, 10^4) are warned about. A
non-zero `principal_point_offset_*` is refused.

**Film** `hdrfilm`: `width`, `height` (default 768 x 576), `rfilter`: `box`, `tent`
(radius 1: mcrender's `"tent"`), `gaussian` (`stddev` 0.5, Mitsuba's default) ->
mcrender's `"gaussian"` (sigma 0.5 px, truncated at 1.5 px; Mitsuba's is windowed at
4 sigma = 2 px: the weights beyond 1.5 px, `exp(-4.5) = 1.1 %` of the center's and
less, are dropped; warned). Mitsuba splats every sample into the pixels its filter
covers and divides by the summed weights; mcrender draws the film position from the
filter: the same filtered image in the limit, except within the filter's radius of
the border with `sample_border=false` (Mitsuba's default), where Mitsuba cuts the
filter at the film's edge (warned for `tent` and `gaussian`). A crop window is
refused; `pixel_format`, `component_format`, `file_format` and `banner` (the output
file's format) are ignored.

**Sampler** `independent`, `stratified`, `multijitter`, `orthogonal`, `ldsampler`:
`sample_count` -> `spp`, `seed` -> `seed`. mcrender draws its own (stratified)
samples: a different estimator of the same image (mcrender's is unbiased; the seed
seeds mcrender's key, not Mitsuba's sequence). `jitter=false` (a biased fixed grid) is
refused.

**Integrator** `path`: `max_depth` (`-1`, the default: unbounded -> `None`), `rr_depth`
(default 5) -> `RenderSettings`; `hide_emitters=true` is refused. Other integrators
are refused.

**Not supported**: textures (`bitmap`, `checkerboard`, ...: only constant colors),
spectra given per wavelength or by file (`<spectrum value="400:0.5, ...">`; a single
value is gray), `blackbody`, media (`<medium>`), `serialized` meshes, instances and
shape groups, other shapes (`cylinder`, curves), and Mitsuba's `srgb` tag.
"""

import dataclasses
import math
import os
import warnings
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from mcrender.assembly import _assemble, assemble
from mcrender.bsdf import AbstractBSDF, Dielectric, Lambert, Mirror, ModifiedPhong
from mcrender.camera import Camera, CameraError
from mcrender.emitters import ConstantSky, PointLights
from mcrender.io import tessellation
from mcrender.io.mitsuba_document import (
    OBJECT_TAGS,
    PROPERTY_TAGS,
    Document,
    Element,
    MitsubaXMLError,
    Plugin,
    read_document,
)
from mcrender.io.settings import RenderSettings

__all__ = [
    "IOR_PRESETS",
    "MitsubaXMLError",
    "read_mitsuba_settings",
    "read_mitsuba_xml",
]

IOR_PRESETS = {
    "vacuum": 1.0,
    "helium": 1.000036,
    "hydrogen": 1.000132,
    "air": 1.000277,
    "carbon dioxide": 1.00045,
    "water": 1.333,
    "acetone": 1.36,
    "ethanol": 1.361,
    "carbon tetrachloride": 1.461,
    "glycerol": 1.4729,
    "benzene": 1.501,
    "silicone oil": 1.52045,
    "bromine": 1.661,
    "water ice": 1.31,
    "fused quartz": 1.458,
    "pyrex": 1.47,
    "acrylic glass": 1.49,
    "polypropylene": 1.49,
    "bk7": 1.5046,
    "sodium chloride": 1.544,
    "amber": 1.55,
    "pet": 1.575,
    "diamond": 2.419,
}
"""Mitsuba 3's named indices of refraction for `int_ior`/`ext_ior` (read from Mitsuba 3.9)."""

_SHAPES = ("obj", "ply", "rectangle", "cube", "disk", "sphere")
_BSDFS = ("diffuse", "conductor", "dielectric", "twosided", "phong")
_EMITTERS = ("area", "point", "constant")
_SENSORS = ("perspective", "thinlens")
_FILTERS = {"box": "box", "tent": "tent", "gaussian": "gaussian"}
_SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")
_FILM_DIAGONAL_MM = math.hypot(36.0, 24.0)
"""The diagonal of 35 mm film (36 x 24 mm), for `focal_length`."""


def _unsupported(element: Element, kind: str, supported: Sequence[str], hint: str = ""):
    """The error for a plugin type outside the subset."""
    return element.error(
        f"the {kind} type {element.type!r} is not supported by mcrender (supported: "
        f"{', '.join(supported)}).{' ' + hint if hint else ''}"
    )


# ----- settings: sensor, film, sampler, integrator --------------------------------------


def _film(element: Element | None, document: Document) -> tuple[int, int, str, bool]:
    """`(width, height, pixel filter, sample_border)` of an `hdrfilm` (defaults if absent)."""
    if element is None:
        return 768, 576, "gaussian", False
    if element.type != "hdrfilm":
        raise _unsupported(element, "film", ("hdrfilm",))
    film = Plugin(element, document)
    width, height = film.integer("width", 768), film.integer("height", 576)
    if width < 1 or height < 1:
        raise element.error(f"the film size must be positive, got {width} x {height}.")
    crop = {n: film.integer(n, None) for n in ("crop_width", "crop_height")}
    offsets = {n: film.integer(n, 0) for n in ("crop_offset_x", "crop_offset_y")}
    cropped = any(
        v not in (None, full) for v, full in zip(crop.values(), (width, height), strict=True)
    )
    if cropped or any(offsets.values()):
        raise element.error(
            "a crop window is not supported; render the whole film (remove the crop_* properties)."
        )
    sample_border = film.boolean("sample_border", False)
    film.ignore("pixel_format", "component_format", "file_format", "banner")
    filters = film.nested("rfilter")
    film.finish(allowed_objects=("rfilter",))
    if len(filters) > 1:
        raise filters[1][1].error("a film has one reconstruction filter.")
    pixel_filter = _filter(filters[0][0], document) if filters else "gaussian"
    return width, height, pixel_filter, sample_border


def _filter(element: Element, document: Document) -> str:
    """mcrender's pixel filter for an `<rfilter>` (`box`, `tent` radius 1, `gaussian` 0.5)."""
    if element.type not in _FILTERS:
        raise _unsupported(element, "reconstruction filter", tuple(_FILTERS))
    plugin = Plugin(element, document)
    if element.type == "tent":
        radius = plugin.float("radius", 1.0)
        if radius != 1.0:
            raise element.error(f"mcrender's tent filter has radius 1 pixel, got {radius}.")
    if element.type == "gaussian":
        stddev = plugin.float("stddev", 0.5)
        if stddev != 0.5:
            raise element.error(
                f"mcrender's Gaussian filter has a standard deviation of 0.5 pixels, got {stddev}."
            )
    plugin.finish()
    return _FILTERS[element.type]


def _sampler(element: Element | None, document: Document) -> tuple[int, int]:
    """`(sample_count, seed)` of a sampler (Mitsuba's defaults 4 and 0 if absent)."""
    if element is None:
        return 4, 0
    if element.type not in _SAMPLERS:
        raise _unsupported(element, "sampler", _SAMPLERS)
    sampler = Plugin(element, document)
    spp, seed = sampler.integer("sample_count", 4), sampler.integer("seed", 0)
    if not sampler.boolean("jitter", True):
        raise element.error(
            "jitter=false places every sample at its stratum's center, a biased estimator "
            "that mcrender does not reproduce; remove it."
        )
    sampler.ignore("strength")
    sampler.finish()
    if spp < 1:
        raise element.error(f"sample_count must be >= 1, got {spp}.")
    return spp, seed


def _integrator(element: Element | None, document: Document) -> dict:
    """`RenderSettings` fields of the `path` integrator (none without an integrator)."""
    if element is None:
        return {}
    if element.type != "path":
        raise _unsupported(
            element,
            "integrator",
            ("path",),
            "Pick mcrender's integrator on the command line (--integrator) or in Python.",
        )
    plugin = Plugin(element, document)
    max_depth, rr_depth = plugin.integer("max_depth", -1), plugin.integer("rr_depth", 5)
    if plugin.boolean("hide_emitters", False):
        raise element.error("hide_emitters=true is not supported (emitters are always seen).")
    plugin.finish()
    if max_depth == 0 or max_depth < -1:
        raise element.error(
            f"max_depth must be -1 (unbounded) or at least 1 segment, got {max_depth}."
        )
    if rr_depth < 1:
        raise element.error(f"rr_depth must be >= 1, got {rr_depth}.")
    depth = None if max_depth == -1 else max_depth
    return dict(integrator="path", max_depth=depth, rr_depth=rr_depth)


def _scene_objects(document: Document, tag: str) -> list[Element]:
    """The top-level objects with `tag`."""
    return [e for e in document.root.children if e.tag == tag]


def _settings(document: Document, resolution) -> tuple[RenderSettings, Element | None]:
    """The file's `RenderSettings` and its (first) sensor element."""
    sensors = _scene_objects(document, "sensor")
    integrators = _scene_objects(document, "integrator")
    if len(integrators) > 1:
        raise integrators[1].error("a scene has one integrator.")
    fields = _integrator(integrators[0] if integrators else None, document)
    sensor = sensors[0] if sensors else None
    if len(sensors) > 1:
        warnings.warn(
            f"{sensors[1].where()}: the scene has {len(sensors)} sensors; mcrender uses the "
            "first, as Mitsuba renders the first by default.",
            stacklevel=2,
        )
    if sensor is not None:
        if sensor.type not in _SENSORS:
            raise _unsupported(sensor, "sensor", _SENSORS)
        plugin = Plugin(sensor, document)
        films, samplers = plugin.nested("film"), plugin.nested("sampler")
        width, height, pixel_filter, border = _film(films[0][0] if films else None, document)
        spp, seed = _sampler(samplers[0][0] if samplers else None, document)
        if resolution is not None:
            width, height = resolution
        fields.update(spp=spp, seed=seed, resolution=(width, height), pixel_filter=pixel_filter)
        _warn_filter(sensor, pixel_filter, border)
    return RenderSettings(**fields, source=document.path), sensor


def _warn_filter(sensor: Element, pixel_filter: str, sample_border: bool) -> None:
    """The documented approximations of the `gaussian` and `tent` filters, as warnings."""
    if pixel_filter == "gaussian":
        warnings.warn(
            f"{sensor.where()}: Mitsuba's gaussian filter (stddev 0.5, windowed at 2 px) is "
            "rendered with mcrender's (stddev 0.5, truncated at 1.5 px): weights beyond 1.5 px "
            "(at most 1.1 % of the center's) are dropped.",
            stacklevel=2,
        )
    if pixel_filter != "box" and not sample_border:
        warnings.warn(
            f"{sensor.where()}: with sample_border=false Mitsuba cuts the {pixel_filter} filter "
            "at the film's edge; mcrender's filter reaches past it, so pixels within the "
            "filter's radius of the border differ slightly (as with sample_border=true).",
            stacklevel=2,
        )


def _similarity(linear: np.ndarray) -> bool:
    """Whether `linear` is a rotation (possibly mirrored) times a uniform scale."""
    gram = linear.T @ linear
    scale = np.trace(gram) / 3.0
    return scale > 0 and np.allclose(gram, scale * np.eye(3), rtol=0, atol=1e-6 * scale)


def _vertical_fov(plugin: Plugin) -> tuple[float, str]:
    """`(fov, fov_axis)` from `fov`/`fov_axis` or `focal_length` (35 mm equivalent)."""
    element = plugin.element
    fov = plugin.float("fov", None)
    focal = plugin.string("focal_length", None)
    axis = plugin.string("fov_axis", "x")
    if fov is not None and focal is not None:
        raise element.error("give either fov or focal_length, not both.")
    if fov is not None:
        return fov, axis
    text = (focal or "50mm").strip()
    try:
        millimetres = float(text[:-2] if text.endswith("mm") else text)
    except ValueError:
        raise element.error(f"the focal_length {text!r} is not of the form 50mm.") from None
    if not millimetres > 0:
        raise element.error(f"the focal_length must be positive, got {text!r}.")
    return math.degrees(2.0 * math.atan(_FILM_DIAGONAL_MM / (2.0 * millimetres))), "diagonal"


def _camera(sensor: Element, document: Document, resolution: tuple[int, int]) -> Camera:
    """The mcrender `Camera` of a `perspective` or `thinlens` sensor (module docstring)."""
    if sensor.type not in _SENSORS:
        raise _unsupported(sensor, "sensor", _SENSORS)
    plugin = Plugin(sensor, document)
    to_world = plugin.transform("to_world")
    m = np.eye(4) if to_world is None else to_world
    linear = m[:3, :3]
    if not _similarity(linear):
        raise sensor.error(
            "the sensor's to_world has a shear or a non-uniform scale, which would distort "
            "the image; use a rotation, translation and uniform scale."
        )
    fov, fov_axis = _vertical_fov(plugin)
    for name in ("principal_point_offset_x", "principal_point_offset_y"):
        if plugin.float(name, 0.0) != 0.0:
            raise sensor.error(f"{name} (an off-center principal point) is not supported.")
    shutter = (plugin.float("shutter_open", 0.0), plugin.float("shutter_close", 0.0))
    lens = {}
    if sensor.type == "thinlens":
        radius = plugin.float("aperture_radius", None)
        focus = plugin.float("focus_distance", None)
        if radius is None or focus is None:
            raise sensor.error("a thinlens sensor needs aperture_radius and focus_distance.")
        lens = dict(aperture_radius=radius, focus_distance=focus)
    near, far = plugin.float("near_clip", 0.01), plugin.float("far_clip", 1e4)
    if (near, far) != (0.01, 1e4):
        warnings.warn(
            f"{sensor.where()}: near_clip {near} and far_clip {far} are ignored (mcrender has "
            "no clipping planes): geometry nearer or farther than them, which Mitsuba hides, "
            "is rendered.",
            stacklevel=2,
        )
    plugin.finish(allowed_objects=("film", "sampler"))
    eye = m[:3, 3]
    forward = linear @ np.array([0.0, 0.0, 1.0])
    up = linear @ np.array([0.0, 1.0, 0.0])
    try:
        camera = Camera.look_at(
            eye,
            eye + forward / np.linalg.norm(forward),
            up,
            fov=fov,
            fov_axis=fov_axis,
            resolution=resolution,
            shutter=shutter,
            **lens,
        )
    except CameraError as err:
        raise sensor.error(str(err)) from None
    if np.linalg.det(linear) < 0:  # Mitsuba's film +x is -to_world x, mirrored or not
        camera = dataclasses.replace(camera, right=-camera.right)
    return camera


def read_mitsuba_settings(
    path: str | os.PathLike, *, parameters=None, resolution: tuple[int, int] | None = None
) -> RenderSettings:
    """The `RenderSettings` of a Mitsuba scene file, without building its geometry.

    **Arguments:**

    - `path`: the `.xml` file.
    - `parameters`: values for `$name` references (as `read_mitsuba_xml`).
    - `resolution`: `(width, height)` replacing the film's size.

    **Returns:** the `RenderSettings` (every field `None` that the file leaves unsaid:
    no sensor, no integrator). Raises `MitsubaXMLError` for an unsupported sensor,
    film, filter, sampler or integrator.
    """
    return _settings(read_document(path, parameters), resolution)[0]


# ----- materials -------------------------------------------------------------------------


class _Material:
    """A mapped BSDF: the mcrender model, its sidedness and a name."""

    def __init__(self, bsdf: AbstractBSDF, two_sided: bool, name: str):
        self.bsdf, self.two_sided, self.name = bsdf, two_sided, name


def _reflectance(plugin: Plugin, name: str, default) -> np.ndarray:
    """A color property that must lie in [0, 1] (a reflectance)."""
    element = plugin.properties.get(name)
    value = plugin.rgb(name, default)
    if not (np.all(value >= 0) and np.all(value <= 1)):
        raise element.error(
            f"the reflectance {name!r} {value.tolist()} lies outside [0, 1], which does not "
            "conserve energy."
        )
    return value


def _ior(plugin: Plugin, name: str, default: str) -> float:
    """An index of refraction: a number or one of Mitsuba's named media."""
    element = plugin.properties.get(name)
    if element is not None and element.tag == "string":
        text = plugin.string(name, default)
        if text.lower() not in IOR_PRESETS:
            raise element.error(
                f"unknown medium {text!r} for {name}; Mitsuba's named media are "
                f"{', '.join(sorted(IOR_PRESETS))}."
            )
        return IOR_PRESETS[text.lower()]
    value = plugin.float(name, IOR_PRESETS[default])
    if not value > 0:
        raise element.error(f"{name} must be positive, got {value}.")
    return value


def _diffuse(plugin: Plugin) -> AbstractBSDF:
    return Lambert(jnp.asarray(_reflectance(plugin, "reflectance", 0.5), jnp.float32))


def _conductor(plugin: Plugin, approximate: bool) -> AbstractBSDF:
    element = plugin.element
    material = plugin.string("material", "none")
    tint = _reflectance(plugin, "specular_reflectance", 1.0)
    eta, k = plugin.rgb("eta", None), plugin.rgb("k", None)
    if material.lower() != "none":
        raise element.error(
            f"the conductor preset {material!r} has a Fresnel reflectance that changes with "
            "the angle of incidence (from spectral data mcrender does not ship); mcrender's "
            'Mirror has a constant reflectance. Use material="none" with specular_reflectance '
            "for an ideal mirror."
        )
    if eta is None and k is None:
        return Mirror(jnp.asarray(tint, jnp.float32))
    if not approximate:
        raise element.error(
            "a conductor with eta/k has a Fresnel reflectance that changes with the angle of "
            "incidence; mcrender's Mirror has a constant one. Pass approximate_conductors=True "
            "to use the normal-incidence reflectance (warned), or remove eta/k for Mitsuba's "
            "ideal mirror."
        )
    eta = np.zeros(3) if eta is None else eta
    k = np.ones(3) if k is None else k
    r0 = ((eta - 1.0) ** 2 + k**2) / ((eta + 1.0) ** 2 + k**2)
    warnings.warn(
        f"{element.where()}: the conductor is approximated by a mirror of its normal-incidence "
        f"reflectance {np.round(r0 * tint, 4).tolist()} (its Fresnel reflectance rises to 1 "
        "at grazing angles).",
        stacklevel=2,
    )
    return Mirror(jnp.asarray(r0 * tint, jnp.float32))


def _dielectric(plugin: Plugin) -> AbstractBSDF:
    for name in ("specular_reflectance", "specular_transmittance"):
        value = plugin.rgb(name, 1.0)
        if not np.all(value == 1.0):
            raise plugin.properties[name].error(
                f"{name} other than 1 (Mitsuba advises against it) is not supported."
            )
    interior, exterior = _ior(plugin, "int_ior", "bk7"), _ior(plugin, "ext_ior", "air")
    return Dielectric(jnp.asarray(interior / exterior, jnp.float32))


def _phong(plugin: Plugin) -> AbstractBSDF:
    kd = _reflectance(plugin, "diffuse_reflectance", 0.5)
    ks = _reflectance(plugin, "specular_reflectance", 0.2)
    exponent = plugin.float("exponent", 30.0)
    if np.any(kd + ks > 1.0):
        raise plugin.element.error(
            f"diffuse_reflectance + specular_reflectance = {(kd + ks).tolist()} exceeds 1; "
            "Mitsuba 0.6 would rescale both, mcrender asks you to (so that the model conserves "
            "energy as written)."
        )
    if not exponent >= 0:
        raise plugin.element.error(f"the Phong exponent must be >= 0, got {exponent}.")
    return ModifiedPhong(
        jnp.asarray(kd, jnp.float32), jnp.asarray(ks, jnp.float32), jnp.float32(exponent)
    )


_BSDF_HINTS = {
    "roughconductor": "Rough microfacet models have no mcrender counterpart; a smooth "
    "'conductor' maps to Mirror.",
    "roughdielectric": "Rough microfacet models have no mcrender counterpart; a smooth "
    "'dielectric' maps to Dielectric.",
    "plastic": "A coated diffuse base has no exact mcrender counterpart.",
    "roughplastic": "A coated diffuse base has no exact mcrender counterpart.",
    "thindielectric": "A thin sheet (two interfaces) has no mcrender counterpart.",
}


# ----- the scene ------------------------------------------------------------------------


class _SceneReader:
    """Walks a `Document` and collects meshes, materials, lights and the camera."""

    def __init__(self, document: Document, options: dict):
        self.document = document
        self.options = options
        self.materials: dict[int, _Material] = {}
        self.parts: list[tuple] = []  # (v, f, normals, material id, velocity)
        self.keys: dict[tuple, int] = {}
        self.table: list[tuple[_Material, tuple, str]] = []  # (material, emission, name)
        self.default: _Material | None = None
        self.black = _Material(Lambert(0.0), False, "default black diffuse (emitters)")
        self.points: list[tuple[np.ndarray, np.ndarray]] = []
        self.skies: list[tuple[np.ndarray, Element]] = []

    def read(self) -> None:
        """Read every top-level object (settings and sensors are read by `_settings`)."""
        for element in self.document.root.children:
            if element.tag == "shape":
                self._shape(element)
            elif element.tag == "bsdf":
                self._bsdf(element)
            elif element.tag == "emitter":
                self._emitter(element)
            elif element.tag in ("sensor", "integrator"):
                continue
            elif element.tag in OBJECT_TAGS:
                raise element.error(self._unsupported_object(element))
            elif element.tag in PROPERTY_TAGS or element.tag == "ref":
                raise element.error("a scene-level property or reference has no meaning here.")
            else:
                raise element.error(f"<{element.tag}> is not an element of Mitsuba's format.")

    @staticmethod
    def _unsupported_object(element: Element) -> str:
        if element.tag == "texture":
            return "textures are not supported (mcrender reads constant colors only)."
        if element.tag in ("medium", "phase", "volume"):
            return "participating media are not supported."
        return f"a top-level <{element.tag}> is not supported (it belongs inside a <sensor>)."

    # --- materials ---

    def _bsdf(self, element: Element, owner: str | None = None) -> _Material:
        """The `_Material` of a BSDF element (each element mapped once, then shared).

        Its name is the BSDF's id, else `owner` (the id of the shape it is written in),
        else its type and line.
        """
        if id(element) in self.materials:
            return self.materials[id(element)]
        plugin = Plugin(element, self.document)
        name = element.attributes.get("id") or owner or f"{element.type} (line {element.line})"
        kind = element.type
        if kind == "twosided":
            material = self._twosided(plugin, name)
        elif kind == "diffuse":
            material = _Material(_diffuse(plugin), False, name)
        elif kind == "conductor":
            bsdf = _conductor(plugin, self.options["approximate_conductors"])
            material = _Material(bsdf, False, name)
        elif kind == "dielectric":
            material = _Material(_dielectric(plugin), False, name)
        elif kind == "phong":
            material = _Material(_phong(plugin), False, name)
        else:
            raise _unsupported(element, "BSDF", _BSDFS, _BSDF_HINTS.get(kind, ""))
        plugin.finish(allowed_objects=("bsdf",) if kind == "twosided" else ())
        self.materials[id(element)] = material
        return material

    def _twosided(self, plugin: Plugin, name: str) -> _Material:
        nested = plugin.nested("bsdf")
        if len(nested) != 1:
            raise plugin.element.error(
                "twosided needs exactly one nested BSDF (mcrender cannot put different BSDFs "
                f"on the two sides), got {len(nested)}."
            )
        inner = self._bsdf(nested[0][0])
        if isinstance(inner.bsdf, Dielectric):
            raise nested[0][1].error("a dielectric cannot be two-sided (its back is its inside).")
        return _Material(inner.bsdf, True, name)

    # --- shapes ---

    def _shape(self, element: Element) -> None:
        plugin = Plugin(element, self.document)
        kind = element.type
        v, f, n, file_normals = self._geometry(plugin)
        m = plugin.transform("to_world")
        if kind == "sphere":
            center = plugin.point("center", np.zeros(3))
            radius = plugin.float("radius", 1.0)
            local = np.eye(4)
            local[:3, :3] *= radius
            local[:3, 3] = center
            m = local if m is None else m @ local
        if kind in ("sphere", "disk") and m is not None and not _similarity(m[:3, :3]):
            raise element.error(
                f"a {kind} cannot be scaled non-uniformly or sheared (Mitsuba refuses it too)."
            )
        flip = plugin.boolean("flip_normals", False)
        plugin.ignore("flip_tex_coords", "silhouette_sampling_weight")
        bsdfs, lights = plugin.nested("bsdf"), plugin.nested("emitter")
        plugin.finish(allowed_objects=("bsdf", "emitter"))
        if len(bsdfs) > 1:
            raise bsdfs[1][1].error("a shape has one BSDF.")
        name = element.attributes.get("id")
        emission = self._area_emission(lights)
        if bsdfs:
            material = self._bsdf(bsdfs[0][0], name)
        else:
            material = self._default_material(emissive=bool(lights))
        if m is not None:
            if kind in ("obj", "ply") and not file_normals and np.linalg.det(m[:3, :3]) < 0:
                warnings.warn(
                    f"{element.where()}: a mirroring to_world keeps the front side of this "
                    "mesh (the winding is reversed); Mitsuba up to 3.9 flips the front side of "
                    "a mirrored mesh whose file has no vertex normals (later versions keep it).",
                    stacklevel=2,
                )
            v, f, n = _transformed(v, f, n, m)
        if flip:
            f, n = f[:, ::-1], (None if n is None else -n)
        self._add_part(v, f, n, material, emission, name, element)

    def _geometry(self, plugin: Plugin):
        kind = plugin.element.type
        if kind in ("obj", "ply"):
            return self._mesh_file(plugin)
        if kind == "rectangle":
            return (*tessellation.rectangle(), False)
        if kind == "cube":
            return (*tessellation.cube(), False)
        if kind == "disk":
            return (*tessellation.disk(self.options["disk_segments"]), False)
        if kind == "sphere":
            return (*tessellation.sphere(self.options["sphere_subdivisions"]), False)
        hint = ""
        if kind == "serialized":
            hint = "Convert the mesh to PLY (e.g. with Mitsuba's Python API) and use type 'ply'."
        raise _unsupported(plugin.element, "shape", _SHAPES, hint)

    def _mesh_file(self, plugin: Plugin):
        import trimesh

        from mcrender.io.mesh_files import _scene_instances

        element = plugin.element
        filename = plugin.string("filename", None)
        if filename is None:
            raise element.error("an obj or ply shape needs a `filename`.")
        path = self.document.find_file(filename, element)
        face_normals = plugin.boolean("face_normals", False)
        try:
            loaded = trimesh.load(path, file_type=element.type, force="scene", process=False)
            instances = _scene_instances(loaded, "file")
        except Exception as err:  # trimesh raises many types for malformed files
            raise element.error(
                f"could not read {filename!r} as {element.type.upper()} ({type(err).__name__}: "
                f"{err})."
            ) from None
        if not instances:
            raise element.error(f"{filename!r} has no triangles.")
        parts = [(v, f, n, 0, np.zeros(3)) for _, v, f, n in instances]
        v, f, _, normals, _ = _assemble(parts)
        file_normals = normals is not None
        if face_normals:
            normals = None
        elif normals is None:
            normals = tessellation.angle_weighted_normals(v, f)
        return v, f, normals, file_normals

    def _default_material(self, emissive: bool) -> _Material:
        """Mitsuba's BSDF of a shape without one: a one-sided `diffuse` of reflectance 0.5,
        or 0 for a shape with an emitter."""
        if emissive:
            return self.black
        if self.default is None:
            self.default = _Material(Lambert(0.5), False, "default diffuse")
        return self.default

    def _area_emission(self, lights) -> tuple[float, float, float]:
        if not lights:
            return (0.0, 0.0, 0.0)
        if len(lights) > 1:
            raise lights[1][1].error("a shape has at most one emitter.")
        element = lights[0][0]
        if element.type != "area":
            raise element.error(
                f"a shape's emitter must be 'area', got {element.type!r} (point and constant "
                "lights go at the top level)."
            )
        plugin = Plugin(element, self.document)
        radiance = plugin.rgb("radiance", 1.0)
        plugin.ignore("sampling_weight")
        plugin.finish()
        if np.any(radiance < 0):
            raise element.error(f"the radiance {radiance.tolist()} is negative.")
        return tuple(float(x) for x in radiance)

    def _add_part(self, v, f, normals, material, emission, name, element) -> None:
        key = (id(material), emission)
        if key not in self.keys:
            self.keys[key] = len(self.table)
            label = material.name
            if any(emission):
                label = name or f"{material.name} + area light (line {element.line})"
            self.table.append((material, emission, label))
        self.parts.append((v, f, normals, self.keys[key], np.zeros(3)))

    # --- lights ---

    def _emitter(self, element: Element) -> None:
        plugin = Plugin(element, self.document)
        if element.type == "point":
            to_world = plugin.transform("to_world")
            position = plugin.point("position", None)
            if to_world is not None and position is not None:
                raise element.error("give a point light's position or its to_world, not both.")
            if position is None:
                position = np.zeros(3) if to_world is None else to_world[:3, 3]
            intensity = plugin.rgb("intensity", 1.0)
            plugin.ignore("sampling_weight")
            plugin.finish()
            if np.any(intensity < 0):
                raise element.error(f"the intensity {intensity.tolist()} is negative.")
            self.points.append((position, intensity))
        elif element.type == "constant":
            radiance = plugin.rgb("radiance", 1.0)
            plugin.ignore("sampling_weight")
            plugin.finish()
            if np.any(radiance < 0):
                raise element.error(f"the radiance {radiance.tolist()} is negative.")
            if self.skies:
                raise element.error(
                    f"a scene has at most one environment emitter ({self.skies[0][1].where()} "
                    "is the first)."
                )
            self.skies.append((radiance, element))
        elif element.type == "area":
            raise element.error("an area emitter belongs inside the <shape> that emits.")
        else:
            raise _unsupported(
                element,
                "emitter",
                _EMITTERS,
                "Environment maps, directional and spot lights have no mcrender counterpart.",
            )

    def emitters(self) -> list:
        out = []
        if self.points:
            positions = np.stack([p for p, _ in self.points])
            intensities = np.stack([i for _, i in self.points])
            out.append(PointLights(positions, intensities))
        if self.skies:
            out.append(ConstantSky(jnp.asarray(self.skies[0][0], jnp.float32)))
        return out


def _transformed(v, f, normals, m):
    """Vertices by the affine map `m`, normals by the inverse transpose, winding kept
    frontal (reversed under a mirroring transform)."""
    linear, shift = m[:3, :3], m[:3, 3]
    v = v @ linear.T + shift
    if normals is not None:
        normals = normals @ np.linalg.inv(linear)  # rows: n^T M^-1 = (M^-T n)^T
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.where(length > 0, normals / np.where(length > 0, length, 1.0), 0.0)
    if np.linalg.det(linear) < 0:
        f = f[:, ::-1]
    return v, f, normals


def read_mitsuba_xml(
    path: str | os.PathLike,
    *,
    camera: Camera | None = None,
    emitters: Sequence = (),
    two_sided: bool | None = None,
    light_selection: str = "power",
    parameters=None,
    resolution: tuple[int, int] | None = None,
    sphere_subdivisions: int = 4,
    disk_segments: int = 128,
    approximate_conductors: bool = False,
) -> tuple[dict, RenderSettings]:
    """Read a Mitsuba 3 scene file: the fields of a `Scene` and its `RenderSettings`.

    **Arguments:**

    - `path`: the `.xml` file.
    - `camera`: a `Camera` replacing the file's sensor (default: the file's, or none).
    - `emitters`: extra `PointLights` / `ConstantSky` added to the file's lights.
    - `two_sided`: `None` keeps each BSDF's sidedness as Mitsuba has it (one-sided
      unless wrapped in `twosided`); `True`/`False` makes every opaque material
      two-sided/one-sided (dielectrics always keep their orientation).
    - `light_selection`: `"power"` or `"uniform"`.
    - `parameters`: values for the file's `$name` references (Mitsuba's `-D`).
    - `resolution`: `(width, height)` replacing the film's size (the camera keeps the
      file's field of view along its `fov_axis`).
    - `sphere_subdivisions`: icosphere subdivisions of a `sphere` (default 4: 5,120
      triangles; each level quadruples them).
    - `disk_segments`: triangles of a `disk` (default 128).
    - `approximate_conductors`: map a conductor with explicit `eta`/`k` to a mirror of
      its normal-incidence reflectance (warned) instead of refusing it.

    **Returns:** `(fields, settings)`: the fields of a validated `Scene` (`assemble`) and
    the file's `RenderSettings`. Raises `MitsubaXMLError` (a `SceneError`) naming the
    element, line and file of anything outside the supported subset.
    """
    if two_sided is not None and not isinstance(two_sided, bool):
        raise ValueError(f"`two_sided` must be None, True or False, got {two_sided!r}.")
    document = read_document(path, parameters)
    settings, sensor = _settings(document, resolution)
    options = dict(
        sphere_subdivisions=sphere_subdivisions,
        disk_segments=disk_segments,
        approximate_conductors=approximate_conductors,
    )
    reader = _SceneReader(document, options)
    reader.read()
    if not reader.parts:
        raise MitsubaXMLError(f"The Mitsuba scene file {document.path!r} has no shapes.")
    if camera is None and sensor is not None:
        camera = _camera(sensor, document, settings.resolution)
    vertices, faces, ids, normals, _ = _assemble(reader.parts)
    materials = [m for m, _, _ in reader.table]
    flags = [m.two_sided if two_sided is None else two_sided for m in materials]
    flags = [
        False if isinstance(m.bsdf, Dielectric) else s
        for m, s in zip(materials, flags, strict=True)
    ]
    fields = assemble(
        vertices=vertices,
        faces=faces,
        material_ids=ids,
        bsdfs=[m.bsdf for m in materials],
        names=[label for _, _, label in reader.table],
        emission=np.asarray([e for _, e, _ in reader.table], np.float64),
        normals=normals,
        velocities=None,
        extra_emitters=[*reader.emitters(), *emitters],
        camera=camera,
        light_selection=light_selection,
        source=f"Mitsuba scene file {document.path!r}",
        two_sided=flags,
    )
    return fields, settings
