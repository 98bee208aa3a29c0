"""The `mcrender` command line: render a scene, or run the experiments.

    mcrender render [SCENE | cornell-box] [-D NAME=VALUE]
                    [--integrator path|light|bdpt|photon|sppm|ao|direct|radiosity]
                    [--spp N] [--resolution WxH] [--max-depth D|inf] [--roulette] [--filter F]
                    [--camera auto|file] [--view DIR] [--look-from P] [--look-at P] [--fov DEG]
                    [--sky RADIANCE] [--headlight [BRIGHTNESS]] [--seed S] [--out FILE] [--stderr]
    mcrender experiment NAME | all [--quick] [--out DIR]

`mcrender render` alone renders the built-in Cornell box with the MIS path tracer. A
Mitsuba scene (`.xml`) renders with its own samples, resolution, depth and pixel filter
unless the command line overrides them; a mesh file without a camera is framed
automatically, and one without lights can be lit with `--sky` or `--headlight`.
"""

import argparse
import math
import pathlib
import runpy
import sys
import time
import warnings

BUILTIN_SCENES = ("cornell-box", "cornell-spheres", "caustic", "ao-scene", "large-mesh")
INTEGRATORS = ("path", "light", "bdpt", "photon", "sppm", "ao", "direct", "radiosity")
EXPERIMENTS_DIR = pathlib.Path(__file__).resolve().parent.parent / "experiments"
VIEWS = {
    "front": (0.0, 0.0, 1.0),
    "back": (0.0, 0.0, -1.0),
    "right": (1.0, 0.0, 0.0),
    "left": (-1.0, 0.0, 0.0),
    "top": (0.0, 1.0, 0.0),
    "bottom": (0.0, -1.0, 0.0),
}
"""Named directions for `--view`: from the scene's center towards the camera (y is up)."""

DEFAULTS = dict(spp=64, resolution=(256, 256), max_depth=8, rr_depth=3, pixel_filter="box")
"""What `render` uses where neither the command line nor the scene file says."""


def _resolution(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"resolution must look like 256x256, got {text!r}"
        ) from None
    if w < 1 or h < 1:
        raise argparse.ArgumentTypeError(f"resolution must be positive, got {text!r}")
    return w, h


def _aov_list(text: str) -> tuple[str, ...]:
    from mcrender.film import AOVS

    names = tuple(n.strip() for n in text.split(",") if n.strip())
    for name in names:
        if name not in AOVS:
            raise argparse.ArgumentTypeError(f"unknown AOV {name!r}; choose from {', '.join(AOVS)}")
    return names


def _crop(text: str) -> tuple[int, int, int, int]:
    try:
        x0, y0, x1, y1 = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"crop must look like 16,16,48,40, got {text!r}") from None
    return x0, y0, x1, y1


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def _depth(text: str) -> int | float:
    """A positive number of path segments, or `inf` / `-1` (Mitsuba's spelling): no limit."""
    if text.lower() in ("inf", "infinity", "-1"):
        return math.inf
    try:
        return _positive(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"must be a positive integer, or inf (or -1) for no limit, got {text!r}"
        ) from None


def _vector(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"must be three numbers X,Y,Z, got {text!r}")
    return values


def _view(text: str) -> tuple[float, float, float]:
    if text.lower() in VIEWS:
        return VIEWS[text.lower()]
    try:
        direction = _vector(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(
            f"must be one of {', '.join(VIEWS)} or a direction X,Y,Z, got {text!r}"
        ) from None
    if not any(direction):
        raise argparse.ArgumentTypeError("the view direction must not be zero")
    return direction


def _radiance(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(x) for x in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) == 1:
        values = values * 3
    if len(values) != 3 or not all(math.isfinite(v) and v >= 0 for v in values):
        raise argparse.ArgumentTypeError(
            f"must be a radiance >= 0: one number (gray) or R,G,B, got {text!r}"
        )
    return values


def _definition(text: str) -> tuple[str, str]:
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"must look like NAME=VALUE, got {text!r}")
    return name.strip(), value


def _nonnegative(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"must be a number >= 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    from mcrender.render import FILTERS  # imports JAX without starting it (use_cpu_cores)

    parser = argparse.ArgumentParser(
        prog="mcrender", description="A differentiable Monte Carlo rendering lab in JAX."
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    r = commands.add_parser("render", help="render a scene to EXR or PNG")
    r.add_argument(
        "scene",
        nargs="?",
        default="cornell-box",
        help="a Mitsuba 3 scene (.xml), a mesh file (OBJ, PLY, STL, GLB) or a built-in scene: "
        f"{', '.join(BUILTIN_SCENES)} (default: cornell-box)",
    )
    r.add_argument(
        "-D",
        "--define",
        type=_definition,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a Mitsuba scene's parameter: the value of $NAME (repeatable; Mitsuba's -D)",
    )
    r.add_argument("--integrator", choices=INTEGRATORS, default="path", help="default: path")
    r.add_argument(
        "--strategy",
        default=None,
        help="path: implicit|explicit|mis (default mis); direct: light|bsdf|cosine|mis "
        "(default mis); ao: sphere|hemisphere|cosine (default cosine)",
    )
    r.add_argument(
        "--spp",
        type=_positive,
        default=None,
        help="samples per pixel (default: the scene file's, else 64)",
    )
    r.add_argument(
        "--resolution",
        type=_resolution,
        default=None,
        help="WxH (default: the scene file's, else 256x256)",
    )
    r.add_argument(
        "--max-depth",
        type=_depth,
        default=None,
        help="path, light, photon, sppm: the largest number of path segments, or inf (or -1, "
        "Mitsuba's spelling) for no limit, which turns Russian roulette on (default: the scene "
        "file's, else 8)",
    )
    r.add_argument(
        "--roulette",
        action="store_true",
        default=None,
        help="path: Russian roulette from --rr-depth segments on (unbiased). On the Cornell box "
        "at depth 8 it gives 1.27x camera paths/s, at more variance per path "
        "(benchmarks/RESULTS.md, round 4). Default: off, or as the Mitsuba file says",
    )
    r.add_argument(
        "--rr-depth",
        type=_positive,
        default=None,
        help="path: segments before roulette starts (default: the scene file's, else 3)",
    )
    r.add_argument(
        "--filter",
        choices=FILTERS,
        default=None,
        help="the pixel filter (default: the scene file's, else box)",
    )
    photon = r.add_argument_group("photon mapping (--integrator photon, sppm)")
    photon.add_argument(
        "--photons",
        type=_positive,
        default=200_000,
        help="photon: light paths traced for the global map and for the caustic map; sppm: "
        "light paths per pass (--spp passes). Default 200000",
    )
    photon.add_argument(
        "--photon-k",
        type=_positive,
        default=50,
        help="photon: photons per density estimate (k nearest neighbours; default 50)",
    )
    photon.add_argument(
        "--gather-rays",
        type=_positive,
        default=16,
        help="photon: final-gather rays per camera sample (default 16)",
    )
    photon.add_argument(
        "--no-final-gather",
        action="store_true",
        help="photon: show the global photon map directly at the visible points",
    )
    photon.add_argument(
        "--alpha",
        type=float,
        default=2.0 / 3.0,
        help="sppm: the fraction of new photons kept each pass, in (0, 1) (default 2/3)",
    )
    photon.add_argument(
        "--radius",
        type=float,
        default=None,
        help="sppm: the initial gather radius in scene units (default: from a pilot pass)",
    )
    r.add_argument(
        "--patch-resolution",
        type=_positive,
        default=5,
        help="radiosity: patch edges per scene extent (default 5: ~2,000 patches in the box)",
    )
    camera = r.add_argument_group("camera (for scene files; built-in scenes have their own)")
    camera.add_argument(
        "--camera",
        choices=("auto", "file"),
        default=None,
        help="auto: frame the scene's bounding box from --view; file: the scene file's camera "
        "(default: the file's if it has one, else auto)",
    )
    camera.add_argument(
        "--view",
        type=_view,
        default=None,
        help="auto: the direction from the scene's center to the camera: "
        f"{', '.join(VIEWS)} or X,Y,Z (default 0,0.3,1: the front, slightly above)",
    )
    camera.add_argument("--look-from", type=_vector, default=None, help="the camera position X,Y,Z")
    camera.add_argument(
        "--look-at",
        type=_vector,
        default=None,
        help="the point X,Y,Z the camera looks at (default: the bounding box's center)",
    )
    camera.add_argument("--up", type=_vector, default=None, help="the up direction (default 0,1,0)")
    camera.add_argument(
        "--fov", type=_nonnegative, default=None, help="the field of view in degrees (default 40)"
    )
    camera.add_argument(
        "--fov-axis",
        choices=("x", "y", "diagonal", "smaller", "larger"),
        default="y",
        help="the image axis --fov spans (default y)",
    )
    lights = r.add_argument_group("lights added to the scene (e.g. for a mesh without any)")
    lights.add_argument(
        "--sky",
        type=_radiance,
        default=None,
        metavar="RADIANCE",
        help="a constant sky of this radiance: one number (gray) or R,G,B",
    )
    lights.add_argument(
        "--headlight",
        type=_nonnegative,
        nargs="?",
        const=1.0,
        default=None,
        metavar="BRIGHTNESS",
        help="a point light just above the camera, bright enough that a white diffuse surface "
        "facing it at the look-at point (on the view axis, as far as the scene's center) has "
        "radiance BRIGHTNESS (default 1)",
    )
    r.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the jax.random key seed (default: the Mitsuba sampler's seed, else 0)",
    )
    r.add_argument(
        "--out",
        type=pathlib.Path,
        default=pathlib.Path("results/render.png"),
        help=".png (sRGB, tone mapped) or .exr (linear float32); default results/render.png."
        " A linear .exr is written beside every .png.",
    )
    r.add_argument(
        "--stderr",
        action="store_true",
        help="also write each pixel's standard error as the EXR layer 'stderr' (stderr.R/G/B)",
    )
    r.add_argument(
        "--aov",
        type=_aov_list,
        default=(),
        help="first-hit values to write beside the image as EXR layers, the inputs denoisers "
        "take: a comma-separated subset of albedo,normal,depth,position",
    )
    r.add_argument(
        "--crop",
        type=_crop,
        default=None,
        help="X0,Y0,X1,Y1: render only that window of the film (same pixels as the whole)",
    )
    r.add_argument("--exposure", type=float, default=1.0, help="PNG exposure multiplier")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.add_argument(
        "--cpu-devices",
        type=_positive,
        default=None,
        help="on a CPU: render on this many JAX devices in parallel (default: one per usable "
        "core); the image does not depend on it",
    )

    e = commands.add_parser("experiment", help="run an experiment script (CSV + PNG)")
    e.add_argument("name", help="an experiment name, or 'all'; `mcrender experiment list` lists")
    e.add_argument("--quick", action="store_true", help="a small, fast run")
    e.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    return parser


class CommandError(Exception):
    """A command-line mistake found before rendering; the message is printed as is."""


def _load_scene(args):
    """`(scene, settings)`: a built-in scene or a file (Mitsuba or mesh), before the camera."""
    from mcrender import scenes
    from mcrender.io import MITSUBA_FORMATS, RenderSettings
    from mcrender.scene import load

    builtin = {
        "cornell-box": scenes.cornell_box,
        "cornell-spheres": scenes.cornell_spheres,
        "caustic": scenes.caustic,
        "ao-scene": scenes.ao_scene,
        "large-mesh": scenes.large_mesh,
    }
    path = pathlib.Path(args.scene)
    if args.define and path.suffix.lower() not in MITSUBA_FORMATS:
        raise CommandError("-D/--define sets parameters of Mitsuba scene files (.xml) only.")
    if args.scene in builtin:
        return builtin[args.scene](), RenderSettings()
    if not path.exists():
        raise CommandError(
            f"no such scene file or built-in scene: {args.scene!r} "
            f"(built-ins: {', '.join(BUILTIN_SCENES)})"
        )
    if path.suffix.lower() in MITSUBA_FORMATS:
        parameters = dict(args.define)
        return load(path, parameters=parameters, resolution=args.resolution, with_settings=True)
    return load(path, with_settings=True)


def frame_bounding_box(lo, hi, *, view, fov, fov_axis, resolution, up=(0.0, 1.0, 0.0)):
    """A `Camera` that sees the whole bounding box `[lo, hi]` from the direction `view`.

    The camera looks at the box's center from `center + d view / |view|`, with `d` the
    distance at which the box's bounding sphere (radius `r = |hi - lo| / 2`) fits the
    narrower field of view: `d = r / sin(fov_min / 2)`. If `view` is (nearly) parallel to
    `up`, the up direction becomes `-z` (looking down) or `+z` (looking up).
    """
    import numpy as np

    from mcrender.camera import Camera

    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    center, radius = 0.5 * (lo + hi), max(0.5 * float(np.linalg.norm(hi - lo)), 1e-6)
    direction = np.asarray(view, np.float64) / np.linalg.norm(view)
    up = np.asarray(up, np.float64)
    if abs(np.dot(direction, up)) > 0.999 * np.linalg.norm(up):
        up = np.array([0.0, 0.0, -1.0 if np.dot(direction, up) > 0 else 1.0])
    probe = Camera.look_at(
        center + direction, center, up, fov=fov, fov_axis=fov_axis, resolution=resolution
    )
    tan_y = float(probe.tan_half_fov)
    half = math.atan(min(tan_y, tan_y * probe.aspect))
    eye = center + direction * radius / math.sin(half)
    return Camera.look_at(eye, center, up, fov=fov, fov_axis=fov_axis, resolution=resolution)


def _place_camera(args, scene, settings):
    """The scene with the camera the command line asks for (module docstring)."""
    import dataclasses

    import numpy as np

    from mcrender.camera import Camera, CameraError

    placing = [
        name
        for name in ("view", "look_from", "look_at", "up", "fov")
        if getattr(args, name) is not None
    ]
    builtin = args.scene in BUILTIN_SCENES
    if args.camera == "file" and scene.camera is None:
        raise CommandError(f"--camera file: {scene.source} has no camera; use --camera auto.")
    if args.camera == "file" and placing:
        raise CommandError(
            f"--{placing[0].replace('_', '-')} places a new camera; it cannot be combined with "
            "--camera file."
        )
    if builtin and (args.camera or placing):
        raise CommandError(
            "the built-in scenes have their own cameras; --camera and the "
            "camera placement options apply to scene files."
        )
    resolution = args.resolution or settings.resolution or DEFAULTS["resolution"]
    if builtin or (scene.camera is not None and args.camera != "auto" and not placing):
        if args.resolution is not None and not builtin and settings.resolution is not None:
            return scene  # a Mitsuba file: load() resized the film and kept its fov_axis
        if args.resolution is not None:
            return dataclasses.replace(scene, camera=scene.camera.with_resolution(*resolution))
        return scene
    lo, hi = scene.bounds()
    fov, up = args.fov if args.fov is not None else 40.0, args.up or (0.0, 1.0, 0.0)
    try:
        camera = frame_bounding_box(
            lo,
            hi,
            view=args.view or (0.0, 0.3, 1.0),
            fov=fov,
            fov_axis=args.fov_axis,
            resolution=resolution,
            up=up,
        )
        if args.look_from is not None or args.look_at is not None:
            target = args.look_at if args.look_at is not None else 0.5 * (lo + hi)
            eye = args.look_from if args.look_from is not None else np.asarray(camera.eye)
            camera = Camera.look_at(
                eye, target, up, fov=fov, fov_axis=args.fov_axis, resolution=resolution
            )
    except CameraError as error:
        raise CommandError(str(error)) from None
    return dataclasses.replace(scene, camera=camera)


def _add_lights(args, scene):
    """The scene with `--sky` and `--headlight` added; an error if it then has no light."""
    import numpy as np

    from mcrender.emitters import ConstantSky, PointLights

    extra = []
    if args.sky is not None:
        extra.append(ConstantSky(np.asarray(args.sky, np.float32)))
    if args.headlight is not None:
        cam = scene.camera
        lo, hi = scene.bounds()
        radius = 0.5 * float(np.linalg.norm(np.asarray(hi) - np.asarray(lo)))
        eye, forward = np.asarray(cam.eye), np.asarray(cam.forward)
        position = eye + 0.25 * radius * np.asarray(cam.up)
        # The look-at point: --look-at, else on the view axis as far as the scene's center.
        center = 0.5 * (np.asarray(lo) + np.asarray(hi))
        target = (
            np.asarray(args.look_at)
            if args.look_at is not None
            else (eye + forward * float(np.linalg.norm(center - eye)))
        )
        distance2 = float(np.sum((target - position) ** 2))
        extra.append(PointLights(position[None], np.pi * args.headlight * distance2))
    if extra:
        scene = scene.with_emitters(extra)
    if not scene.emitters.has_lights:
        raise CommandError(
            f"{scene.source}: the scene has no light (no emissive material, point light or "
            "sky), so the image would be black. Light it with --sky 1 (a constant white sky) "
            "and/or --headlight (a point light just above the camera)."
        )
    return scene


def _render_plan(args, settings) -> dict:
    """spp, seed, pixel filter and the path tracer's depth, roulette and roulette depth:
    the command line's, else the scene file's, else `DEFAULTS`."""

    def pick(cli, file, name):
        return cli if cli is not None else (file if file is not None else DEFAULTS[name])

    from_file = settings.integrator == "path"
    if args.max_depth is not None:
        max_depth = None if math.isinf(args.max_depth) else args.max_depth
    elif from_file:
        max_depth = settings.max_depth
    else:
        max_depth = DEFAULTS["max_depth"]
    rr_depth = pick(args.rr_depth, settings.rr_depth, "rr_depth")
    roulette = args.roulette if args.roulette is not None else from_file and settings.roulette
    if max_depth is None:
        roulette = True  # an unbounded depth needs roulette to end paths without bias
    return dict(
        spp=pick(args.spp, settings.spp, "spp"),
        seed=args.seed if args.seed is not None else (settings.seed or 0),
        pixel_filter=pick(args.filter, settings.pixel_filter, "pixel_filter"),
        max_depth=max_depth,
        rr_depth=rr_depth,
        roulette=roulette,
    )


def _integrator(args, scene, plan):
    if args.integrator == "path":
        from mcrender.integrators.path import PathTracer

        return PathTracer(
            strategy=args.strategy or "mis",
            max_depth=plan["max_depth"],
            rr="throughput" if plan["roulette"] else None,
            rr_depth=plan["rr_depth"],
        )
    if args.integrator == "light":
        from mcrender.integrators.light import LightTracer

        return LightTracer(
            max_depth=plan["max_depth"],
            rr="throughput" if plan["roulette"] else None,
            rr_depth=plan["rr_depth"],
        )
    if args.integrator == "bdpt":
        from mcrender.integrators.bdpt import BidirectionalPathTracer

        if plan["max_depth"] is None:
            raise CommandError(
                "bdpt needs a finite --max-depth (its strategies grow as the depth squared)."
            )
        return BidirectionalPathTracer(
            max_depth=plan["max_depth"],
            rr="throughput" if plan["roulette"] else None,
            rr_depth=plan["rr_depth"],
        )
    if args.integrator in ("photon", "sppm"):
        return _photon_integrator(args, scene, plan)
    if args.integrator == "ao":
        from mcrender.integrators.ao import AmbientOcclusion

        return AmbientOcclusion(estimator=args.strategy or "cosine")
    if args.integrator == "direct":
        from mcrender.integrators.direct import DirectLighting

        return DirectLighting(strategy=args.strategy or "mis")
    return _radiosity(scene, args, plan)


def _photon_integrator(args, scene, plan):
    """`photon`: a `PhotonMapper` with its maps traced (prepared); `sppm`: the settings."""
    import jax

    from mcrender.integrators.photon_mapping import PhotonMapper
    from mcrender.integrators.sppm import StochasticPPM

    depth = dict(
        max_depth=plan["max_depth"],
        rr="throughput" if plan["roulette"] else None,
        rr_depth=plan["rr_depth"],
    )
    if args.integrator == "sppm":
        return StochasticPPM(
            photons_per_pass=args.photons,
            alpha=args.alpha,
            initial_radius=args.radius,
            pixel_filter=plan["pixel_filter"],
            **depth,
        )
    mapper = PhotonMapper(
        photons=args.photons,
        caustic_photons=args.photons,
        k=args.photon_k,
        gather_rays=args.gather_rays,
        final_gather=not args.no_final_gather,
        **depth,
    )
    start = time.perf_counter()
    mapper = mapper.prepare(scene, jax.random.key(plan["seed"]))
    caustic = mapper.caustic_map.num_stored if mapper.caustic_map is not None else 0
    print(
        f"photon maps: {mapper.global_map.num_stored:,} global, {caustic:,} caustic photons "
        f"({time.perf_counter() - start:.1f} s)",
        file=sys.stderr,
    )
    return mapper


def _radiosity(scene, args, plan):
    """Mesh into patches, estimate form factors by hemisphere shooting, solve, display."""
    import jax

    from mcrender.integrators import radiosity

    lo, hi = scene.bounds()
    patches = radiosity.mesh_scene(scene, max_edge=float(max(hi - lo)) / args.patch_resolution)
    print(f"radiosity: {patches.num_patches} patches", file=sys.stderr)
    F = radiosity.form_factors(patches, key=jax.random.key(plan["seed"]), method="hemisphere")
    solution = radiosity.solve(F, patches.albedo, patches.emission)
    return radiosity.RadiosityIntegrator(patches, solution, interpolate=True)


def _check_output(args) -> None:
    """The output's format and folder, before any work (a bad --out must not waste a render)."""
    from mcrender import image

    image.check_output_path(args.out)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise CommandError(f"cannot create the folder of --out {args.out}: {error}") from None


def _write_images(args, result, metadata) -> list[pathlib.Path]:
    from mcrender import image

    layers = {"stderr": result.stderr} if args.stderr else {}
    layers.update(result.aovs)
    if args.out.suffix.lower() == ".exr":
        return [image.save(args.out, result.image, layers=layers, metadata=metadata)]
    png = image.save(args.out, result.image, args.exposure, metadata=metadata)
    exr = image.save(args.out.with_suffix(".exr"), result.image, layers=layers, metadata=metadata)
    return [png, exr]


def cmd_render(args) -> int:
    import jax

    from mcrender.render import FILTERS, render, use_cpu_cores
    from mcrender.scene import SceneError

    try:
        _check_output(args)
    except (CommandError, ValueError) as error:
        print(f"mcrender: {error}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        if args.cpu_devices is None:  # a default, not a request: quiet if JAX has started
            warnings.simplefilter("ignore")
        use_cpu_cores(args.cpu_devices)

    try:
        scene, settings = _load_scene(args)
        scene = _add_lights(args, _place_camera(args, scene, settings))
        plan = _render_plan(args, settings)
        if plan["pixel_filter"] not in FILTERS:
            raise CommandError(
                f"{settings.source} asks for the pixel filter {plan['pixel_filter']!r}, which "
                f"this mcrender does not have ({', '.join(FILTERS)}); choose one with --filter."
            )
        integrator = _integrator(args, scene, plan)
        start = time.perf_counter()
        if args.integrator == "sppm":
            from mcrender.integrators.sppm import render_progressive_photons

            if args.aov or args.crop:
                raise CommandError("--aov and --crop are not available with sppm (use photon).")

            result = render_progressive_photons(
                scene,
                integrator,
                passes=plan["spp"],
                key=jax.random.key(plan["seed"]),
                progress=not args.quiet,
            )
        else:
            result = render(
                scene,
                integrator,
                spp=plan["spp"],
                key=jax.random.key(plan["seed"]),
                pixel_filter=plan["pixel_filter"],
                aovs=args.aov,
                crop=args.crop,
                progress=not args.quiet,
            )
    except (CommandError, SceneError, ValueError) as error:
        print(f"mcrender: {error}", file=sys.stderr)
        return 2
    total = time.perf_counter() - start
    height, width = result.image.shape[:2]
    metadata = {
        "software": "mcrender",
        "scene": scene.source,
        "integrator": repr(integrator) if args.integrator != "radiosity" else "radiosity",
        "spp": plan["spp"],
        "seed": plan["seed"],
        "pixel_filter": plan["pixel_filter"],
        **(
            {"max_depth": plan["max_depth"] or "inf", "roulette": plan["roulette"]}
            if args.integrator in ("path", "photon", "sppm")
            else {}
        ),
        "render_seconds": f"{result.seconds:.3f}",
        "compile_seconds": f"{result.compile_seconds:.3f}",
    }
    written = _write_images(args, result, metadata)
    rate = plan["spp"] * width * height / max(result.seconds, 1e-9)
    print(
        f"{width}x{height}, {plan['spp']} spp, {args.integrator}: {total:.1f} s "
        f"(compile {result.compile_seconds:.1f} s, {rate / 1e6:.2f} M samples/s); "
        f"wrote {', '.join(map(str, written))}"
    )
    if result.nonfinite.sum():
        print(f"warning: {int(result.nonfinite.sum())} non-finite samples", file=sys.stderr)
    return 0


def experiment_names() -> list[str]:
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.py") if not p.stem.startswith("_"))


def cmd_experiment(args) -> int:
    names = experiment_names()
    if args.name == "list":
        print("\n".join(names))
        return 0
    chosen = names if args.name == "all" else [args.name]
    unknown = [n for n in chosen if n not in names]
    if unknown:
        print(f"mcrender: no experiment {unknown[0]!r}; choose from: {', '.join(names)}, all")
        return 2
    for name in chosen:
        argv = ["--out", str(args.out)] + (["--quick"] if args.quick else [])
        print(f"== {name} {' '.join(argv)}")
        saved = sys.argv
        sys.argv = [str(EXPERIMENTS_DIR / f"{name}.py"), *argv]
        try:
            runpy.run_path(str(EXPERIMENTS_DIR / f"{name}.py"), run_name="__main__")
        finally:
            sys.argv = saved
    return 0


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    return {"render": cmd_render, "experiment": cmd_experiment}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
