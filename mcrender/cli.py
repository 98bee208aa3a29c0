"""The `mcrender` command line: render a scene, or run the experiments.

    mcrender render [SCENE_FILE | cornell-box] [--integrator path|light|ao|direct|radiosity]
                    [--spp N] [--resolution WxH] [--max-depth D] [--seed S] [--out FILE]
    mcrender experiment NAME | all [--quick] [--out DIR]

`mcrender render` alone renders the built-in Cornell box with the MIS path tracer.
"""

import argparse
import pathlib
import runpy
import sys
import time
import warnings

BUILTIN_SCENES = ("cornell-box", "cornell-spheres", "caustic", "ao-scene", "large-mesh")
INTEGRATORS = ("path", "light", "ao", "direct", "radiosity")
EXPERIMENTS_DIR = pathlib.Path(__file__).resolve().parent.parent / "experiments"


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


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mcrender", description="A differentiable Monte Carlo rendering lab in JAX."
    )
    commands = parser.add_subparsers(dest="command", metavar="COMMAND")

    r = commands.add_parser("render", help="render a scene to EXR or PNG")
    r.add_argument(
        "scene",
        nargs="?",
        default="cornell-box",
        help=f"a mesh file (OBJ, PLY, STL, GLB) or a built-in scene: {', '.join(BUILTIN_SCENES)}"
        " (default: cornell-box)",
    )
    r.add_argument("--integrator", choices=INTEGRATORS, default="path", help="default: path")
    r.add_argument(
        "--strategy",
        default=None,
        help="path: implicit|explicit|mis (default mis); direct: light|bsdf|cosine|mis "
        "(default mis); ao: sphere|hemisphere|cosine (default cosine)",
    )
    r.add_argument("--spp", type=_positive, default=64, help="samples per pixel (default 64)")
    r.add_argument("--resolution", type=_resolution, default=None, help="WxH (default 256x256)")
    r.add_argument(
        "--max-depth", type=_positive, default=8, help="path, light: maximum depth (default 8)"
    )
    r.add_argument(
        "--roulette",
        action="store_true",
        help="path: Russian roulette from 3 segments on (unbiased; at a fixed --max-depth it "
        "adds variance without saving time in a vectorized tracer, so it is off by default)",
    )
    r.add_argument(
        "--patch-resolution",
        type=_positive,
        default=5,
        help="radiosity: patch edges per scene extent (default 5: ~2,000 patches in the box)",
    )
    r.add_argument("--seed", type=int, default=0, help="the jax.random key seed (default 0)")
    r.add_argument(
        "--out",
        type=pathlib.Path,
        default=pathlib.Path("results/render.png"),
        help=".png (sRGB, tone mapped) or .exr (linear float32); default results/render.png."
        " A linear .exr is written beside every .png.",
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


def _load_scene(name: str, resolution):
    import equinox as eqx
    import numpy as np

    from mcrender import scene as scene_module
    from mcrender import scenes

    builtin = {
        "cornell-box": scenes.cornell_box,
        "cornell-spheres": scenes.cornell_spheres,
        "caustic": scenes.caustic,
        "ao-scene": scenes.ao_scene,
        "large-mesh": scenes.large_mesh,
    }
    if name in builtin:
        scene = builtin[name]()
    else:
        path = pathlib.Path(name)
        if not path.exists():
            raise SystemExit(
                f"mcrender: no such scene file or built-in scene: {name!r} "
                f"(built-ins: {', '.join(BUILTIN_SCENES)})"
            )
        from mcrender.camera import Camera

        scene = scene_module.load(path)
        if scene.camera is None:  # frame the whole mesh from the front, slightly above
            lo, hi = (np.asarray(b) for b in scene.bounds())
            center, size = (lo + hi) / 2, float(np.max(hi - lo))
            eye = center + np.array([0.0, 0.3 * size, 2.0 * size])
            scene = eqx.tree_at(
                lambda s: s.camera,
                scene,
                Camera.look_at(eye, center, fov=40.0),
                is_leaf=lambda x: x is None,
            )
    if resolution is not None:
        scene = eqx.tree_at(lambda s: s.camera, scene, scene.camera.with_resolution(*resolution))
    return scene


def _integrator(args, scene):
    if args.integrator == "path":
        from mcrender.integrators.path import PathTracer

        return PathTracer(
            strategy=args.strategy or "mis",
            max_depth=args.max_depth,
            rr="throughput" if args.roulette else None,
        )
    if args.integrator == "light":
        from mcrender.integrators.light import LightTracer

        return LightTracer(max_depth=args.max_depth, rr="throughput" if args.roulette else None)
    if args.integrator == "ao":
        from mcrender.integrators.ao import AmbientOcclusion

        return AmbientOcclusion(estimator=args.strategy or "cosine")
    if args.integrator == "direct":
        from mcrender.integrators.direct import DirectLighting

        return DirectLighting(strategy=args.strategy or "mis")
    return _radiosity(scene, args)


def _radiosity(scene, args):
    """Mesh into patches, estimate form factors by hemisphere shooting, solve, display."""
    import jax

    from mcrender.integrators import radiosity

    lo, hi = scene.bounds()
    patches = radiosity.mesh_scene(scene, max_edge=float(max(hi - lo)) / args.patch_resolution)
    print(f"radiosity: {patches.num_patches} patches", file=sys.stderr)
    F = radiosity.form_factors(patches, key=jax.random.key(args.seed), method="hemisphere")
    solution = radiosity.solve(F, patches.albedo, patches.emission)
    return radiosity.RadiosityIntegrator(patches, solution, interpolate=True)


def cmd_render(args) -> int:
    import jax

    from mcrender import image
    from mcrender.render import render, use_cpu_cores
    from mcrender.scene import SceneError

    with warnings.catch_warnings():
        if args.cpu_devices is None:  # a default, not a request: quiet if JAX has started
            warnings.simplefilter("ignore")
        use_cpu_cores(args.cpu_devices)

    try:
        scene = _load_scene(args.scene, args.resolution)
        integrator = _integrator(args, scene)
        start = time.perf_counter()
        result = render(
            scene, integrator, spp=args.spp, key=jax.random.key(args.seed), progress=not args.quiet
        )
    except (SceneError, ValueError) as error:
        print(f"mcrender: {error}", file=sys.stderr)
        return 2
    total = time.perf_counter() - start
    args.out.parent.mkdir(parents=True, exist_ok=True)
    image.save(args.out, result.image, args.exposure)
    written = [args.out]
    if args.out.suffix.lower() == ".png":
        written.append(image.save(args.out.with_suffix(".exr"), result.image))
    width, height = scene.camera.resolution
    rate = args.spp * width * height / max(result.seconds, 1e-9)
    print(
        f"{width}x{height}, {args.spp} spp, {args.integrator}: {total:.1f} s "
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
