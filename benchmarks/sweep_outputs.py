"""Record the outputs of a fixed set of sweeps, and compare two recordings (refactors keep them).

Usage::

    python benchmarks/sweep_outputs.py record /work/sweep-before.npz
    python benchmarks/sweep_outputs.py record /work/sweep-after.npz
    python benchmarks/sweep_outputs.py compare /work/sweep-before.npz /work/sweep-after.npz

The grids cover every dimension of :func:`fltve_lab.run.sweep.run_sweep`: both algorithms (FLTVE
through the compiled sweep, the conventional one through ``simulate``), the formulas and the
start-up, λ = h/ι and ι, band widths (constant) and a time-variant band, the posture task on and
off, home gains c, the paper's path and a circle, and a run that diverges (partial metrics). Each
cell's numbers (steps, errors, violation, drift, fallback steps, cycles, cycle change) and its
engine/failure are saved. ``compare`` prints the largest difference per sweep and fails (exit 1)
above ``--tolerance`` (1e-12 by default) or when an engine or failure text differs.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fltve_lab.run.config import RunConfig
from fltve_lab.run.sweep import run_sweep

_BASE = {"duration": 6.0}

SWEEPS: dict[str, tuple[dict, dict]] = {
    # name: (RunConfig changes, run_sweep grid)
    "paper-both-algorithms": (
        {},
        {"gains": (0.05, 0.1, 0.2, 0.5), "widths_deg": (2.0, 10.0, 30.0), "postures": (True, False),
         "dts": (0.01, 0.05), "home_gains": (0.0, 0.2), "algorithms": ("fltve", "conventional")},
    ),
    "formula-conventional": ({"formula": "conventional"}, {"gains": (0.1, 0.3), "widths_deg": (5.0, 15.0)}),
    "formula-euler": ({"formula": "euler"}, {"gains": (0.1, 0.5), "widths_deg": (5.0, 15.0)}),
    "euler-startup": ({"startup": "euler"}, {"gains": (0.1,), "widths_deg": (1.0, 15.0), "dts": (0.01, 0.1)}),
    "circle-planar12": (
        {"robot": "planar12", "path": "circle", "duration": 12.0},
        {"gains": (0.1, 0.2), "widths_deg": (5.0, 20.0), "home_gains": (0.0, 0.1)},
    ),
    "shrinking-band": ({"limits": "shrinking"}, {"gains": (0.1,), "widths_deg": (10.0,), "algorithms": ("fltve", "conventional")}),
    "zero-width": ({}, {"gains": (0.1,), "widths_deg": (0.0, 0.5)}),
}

FIELDS = ("steps", "steady_error_median", "steady_error_max", "max_limit_violation", "max_posture_drift",
          "fallback_steps", "cycles", "cycle_change")


def _numbers(cell) -> list[float]:
    values = []
    for name in FIELDS:
        value = getattr(cell, name)
        values.append(np.nan if value is None else float(value))
    return values


def record(destination: str) -> None:
    """Run every sweep and save its cells."""
    saved: dict[str, np.ndarray] = {}
    for name, (changes, grid) in SWEEPS.items():
        result = run_sweep(RunConfig(**{**_BASE, **changes}), figures=False, **grid)
        saved[f"{name}/numbers"] = np.array([_numbers(cell) for cell in result.cells])
        saved[f"{name}/labels"] = np.array(
            [f"{c.config.algorithm} dt={c.config.dt} h={c.config.gain} w={c.config.width_deg} "
             f"posture={c.config.posture} c={c.config.home_gain} engine={c.engine} failure={c.failure}"
             for c in result.cells]
        )
        engines = {engine: sum(c.engine == engine for c in result.cells) for engine in ("compiled", "simulate")}
        print(f"{name:28s} cells={len(result.cells)} {engines} throughput={result.throughput:.3g} steps/s")
    np.savez_compressed(destination, **saved)
    print(f"saved {len(saved)} arrays to {destination}")


def compare(before: str, after: str, tolerance: float) -> int:
    """Largest difference per sweep; 1 when any exceeds the tolerance or labels differ."""
    a, b = np.load(before), np.load(after)
    bad = 0
    worst_all = 0.0
    for name in sorted({key.split("/")[0] for key in a.files} | {key.split("/")[0] for key in b.files}):
        if f"{name}/numbers" not in a.files or f"{name}/numbers" not in b.files:
            print(f"{name}: only in one recording")
            bad += 1
            continue
        x, y = a[f"{name}/numbers"], b[f"{name}/numbers"]
        labels_x, labels_y = a[f"{name}/labels"], b[f"{name}/labels"]
        if x.shape != y.shape or not np.array_equal(labels_x, labels_y):
            print(f"{name}: cells differ (shape {x.shape} vs {y.shape} or labels)")
            for lx, ly in zip(labels_x, labels_y):
                if lx != ly:
                    print(f"    {lx}\n != {ly}")
            bad += 1
            continue
        same_nan = np.array_equal(np.isnan(x), np.isnan(y))
        diff = np.where(np.isnan(x) & np.isnan(y), 0.0, np.abs(x - y))
        worst = float(np.nanmax(diff)) if diff.size else 0.0
        worst_all = max(worst_all, worst)
        flag = "" if worst <= tolerance and same_nan else "  <-- above tolerance"
        bad += bool(flag)
        print(f"{name:28s} cells={len(x):4d} largest difference {worst:.3e}{flag}")
    print(f"largest difference {worst_all:.3e}, {bad} problems")
    return 1 if bad else 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    rec = sub.add_parser("record")
    rec.add_argument("destination")
    cmp_ = sub.add_parser("compare")
    cmp_.add_argument("before")
    cmp_.add_argument("after")
    cmp_.add_argument("--tolerance", type=float, default=1e-12)
    args = parser.parse_args(argv)
    if args.command == "record":
        record(args.destination)
        return 0
    return compare(args.before, args.after, args.tolerance)


if __name__ == "__main__":
    sys.exit(main())
