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
