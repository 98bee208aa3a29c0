"""What every experiment script shares: its command line, its output folder, CSV writing."""

import argparse
import csv
import pathlib

import matplotlib

matplotlib.use("Agg")  # experiments write files; they never open windows


def parse_args(description: str, argv=None) -> argparse.Namespace:
    """`--quick` (a small run for the tests), `--out DIR` (default results/), `--seed S`."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--quick", action="store_true", help="a small, fast run (used by tests)")
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("results"))
    parser.add_argument("--seed", type=int, default=0, help="the jax.random key seed")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    return args


def write_csv(path: pathlib.Path, rows: list[dict]) -> None:
    """Write rows (dicts sharing their keys) as CSV with a header."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def equal_time(scene, integrator, key, seconds: float, probe_spp: int = 4, spp: int | None = None):
    """A render of about `seconds` (spp from a probe render's throughput) and its time.

    The probe compiles and measures samples per second; the render then takes a multiple
    of `probe_spp` samples in chunks of `probe_spp` (the probe's compiled chunk), with
    another key. With `spp` given there is no probe: exactly `spp` samples, so that a
    `--quick` run (the tests') gives the same numbers on a loaded machine as on a quiet one.
    The time is the render's own, without compilation (`RenderResult.seconds`).
    """
    import jax

    from mcrender.render import render

    if spp is None:
        probe = render(scene, integrator, spp=probe_spp, key=key)
        rate = probe_spp / max(probe.seconds, 1e-6)
        spp = max(probe_spp, int(round(rate * seconds / probe_spp)) * probe_spp)
    result = render(scene, integrator, spp=spp, key=jax.random.fold_in(key, 1), chunk_spp=probe_spp)
    return result, result.seconds
