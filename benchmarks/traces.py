"""Record the traces of a fixed set of runs, and compare two recordings (refactors keep traces).

Usage::

    python benchmarks/traces.py record /work/traces-before.npz
    python benchmarks/traces.py record /work/traces-after.npz
    python benchmarks/traces.py compare /work/traces-before.npz /work/traces-after.npz
    python benchmarks/traces.py sweep-record /work/sweep-before.npz
    python benchmarks/traces.py sweep-compare /work/sweep-before.npz /work/sweep-after.npz

Each run is recorded twice where the code offers two loops (``simulate(compiled=True)`` and the
per-step loop around ``controller.step``, which is what the lab calls), plus a primed start-up
(:func:`fltve_lab.run.reference.continuous_history`). ``compare`` prints the largest absolute
difference per run and fails (exit 1) above ``--tolerance`` (1e-12 by default). A run whose
algorithm the code does not know (e.g. "qp" before it existed) is skipped and listed.

``sweep-record`` runs grids covering every dimension of :func:`fltve_lab.run.sweep.run_sweep`
(:data:`SWEEPS`: both algorithms, FLTVE through the compiled sweep and the conventional one
through ``simulate``, the formulas and start-up, λ = h/ι and ι, band widths (constant) and a
time-variant band, the posture task on and off, home gains c, the paper's path and a circle,
cells that diverge) and saves each cell's numbers and engine/failure; ``sweep-compare`` prints the
largest difference per sweep and fails above the tolerance or when a cell's label differs.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from fltve_lab.errors import FltveError
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.run.sweep import run_sweep

_BASE = {"duration": 4.0}

CONFIGS: dict[str, dict] = {
    "fltve-planar6-paper": {},
    "conv-planar6-paper": {"algorithm": "conventional"},
    "fltve-planar6-paper-dt0.1": {"dt": 0.1, "duration": 8.0},
    "fltve-planar6-pinv": {"solver": "pinv"},
    "fltve-planar6-euler-startup": {"startup": "euler"},
    "conv-planar6-euler-startup": {"algorithm": "conventional", "startup": "euler"},
    "fltve-planar6-formula-conventional": {"formula": "conventional"},
    "fltve-planar6-formula-euler": {"formula": "euler"},
    "conv-planar6-formula-paper": {"algorithm": "conventional", "formula": "paper"},
    "fltve-planar6-home0.1": {"home_gain": 0.1},
    "fltve-planar6-home0.1-pinv": {"home_gain": 0.1, "solver": "pinv"},
    "fltve-planar6-notask": {"task": "none"},
    "fltve-planar6-lock2-shrinking": {"task": "lock:2", "limits": "shrinking"},
    "fltve-planar6-couple-oscillating": {"task": "couple:1,2", "limits": "oscillating"},
    "fltve-planar6-circle": {"path": "circle"},
    "fltve-planar6-target": {"path": "target"},
    "conv-planar6-target": {"algorithm": "conventional", "path": "target"},
    "fltve-planar6-noise": {"joint_noise_std": 1e-4, "nu_noise_std": 1e-3, "seed": 3},
    "conv-planar6-noise": {"algorithm": "conventional", "joint_noise_std": 1e-4, "nu_noise_std": 1e-3, "seed": 5},
    "fltve-planar6-disturb-periodic": {"nu_constant": 1e-3, "nu_periodic_amplitude": 2e-3, "nu_periodic_period": 2.0, "seed": 1},
    "fltve-planar6-narrow-band": {"width_deg": 2.0},
    "fltve-planar12-circle": {"robot": "planar12", "path": "circle"},
    "conv-planar12-circle": {"robot": "planar12", "algorithm": "conventional", "path": "circle"},
    "fltve-planar12-home-shrinking": {"robot": "planar12", "home_gain": 0.1, "limits": "shrinking"},
    "fltve-arm7-curve3d": {"robot": "arm7", "path": "curve3d", "task": "none"},
    "conv-arm7-curve3d": {"robot": "arm7", "algorithm": "conventional", "path": "curve3d"},
    "fltve-arm7-paper-lock": {"robot": "arm7", "task": "lock:3"},
    "fltve-arm7-home-noise": {"robot": "arm7", "home_gain": 0.1, "joint_noise_std": 1e-4, "seed": 2},
    "fltve-panda-target": {"robot": "panda", "path": "target", "task": "none"},
    "conv-panda-paper": {"robot": "panda", "algorithm": "conventional"},
    "fltve-ur5-circle": {"robot": "ur5", "path": "circle", "task": "none"},
    "qp-planar6-paper": {"algorithm": "qp"},
    "qp-arm7-curve3d": {"algorithm": "qp", "robot": "arm7", "path": "curve3d"},
}

PRIMED = ("fltve-planar6-paper-dt0.1", "fltve-planar6-paper", "fltve-planar6-home0.1")


def _arrays(result) -> dict[str, np.ndarray]:
    out = {"q": result.q, "desired": result.desired, "errors": result.errors, "lower": result.lower}
    if result.slack_upper is not None:
        out["slack_upper"] = result.slack_upper
        out["slack_lower"] = result.slack_lower
    return out


def record(destination: str) -> None:
    """Run every configuration the code knows and save its traces."""
    from fltve_lab.run.reference import continuous_history

    saved: dict[str, np.ndarray] = {}
    for name, changes in CONFIGS.items():
        try:
            config = RunConfig(**{**_BASE, **changes})
        except FltveError as error:
            print(f"skip {name}: {error}")
            continue
        for loop, compiled in (("compiled", True), ("stepped", False)):
            result = simulate(config, compiled=compiled)
            for key, value in _arrays(result).items():
                saved[f"{name}/{loop}/{key}"] = value
            print(f"{name:40s} {loop:9s} steps={len(result.errors)} failure={result.failure}")
        if name in PRIMED:
            result = simulate(config, history=continuous_history(config))
            for key, value in _arrays(result).items():
                saved[f"{name}/primed/{key}"] = value
    np.savez_compressed(destination, **saved)
    print(f"saved {len(saved)} arrays to {destination}")


def compare(before: str, after: str, tolerance: float) -> int:
    """Largest difference per run; 1 when any exceeds the tolerance or a trace is missing."""
    a, b = np.load(before), np.load(after)
    worst: dict[str, float] = {}
    bad = 0
    for key in sorted(set(a.files) | set(b.files)):
        run = key.rsplit("/", 1)[0]
        if key not in a.files or key not in b.files:
            print(f"{key}: only in {'after' if key not in a.files else 'before'}")
            bad += 1
            continue
        x, y = a[key], b[key]
        if x.shape != y.shape:
            print(f"{key}: shape {x.shape} vs {y.shape}")
            bad += 1
            continue
        diff = float(np.max(np.abs(x - y))) if x.size else 0.0
        worst[run] = max(worst.get(run, 0.0), diff)
    for run, diff in worst.items():
        flag = "" if diff <= tolerance else "  <-- above tolerance"
        bad += diff > tolerance
        print(f"{run:55s} {diff:.3e}{flag}")
    print(f"{len(worst)} runs compared, largest difference {max(worst.values(), default=0.0):.3e}, {bad} problems")
    return 1 if bad else 0


_SWEEP_BASE = {"duration": 6.0}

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


def sweep_record(destination: str) -> None:
    """Run every sweep of SWEEPS and save its cells."""
    saved: dict[str, np.ndarray] = {}
    for name, (changes, grid) in SWEEPS.items():
        result = run_sweep(RunConfig(**{**_SWEEP_BASE, **changes}), figures=False, **grid)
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


def sweep_compare(before: str, after: str, tolerance: float) -> int:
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
    sweep_rec = sub.add_parser("sweep-record")
    sweep_rec.add_argument("destination")
    sweep_cmp = sub.add_parser("sweep-compare")
    sweep_cmp.add_argument("before")
    sweep_cmp.add_argument("after")
    sweep_cmp.add_argument("--tolerance", type=float, default=1e-12)
    args = parser.parse_args(argv)
    if args.command in ("record", "sweep-record"):
        (record if args.command == "record" else sweep_record)(args.destination)
        return 0
    return (compare if args.command == "compare" else sweep_compare)(args.before, args.after, args.tolerance)


if __name__ == "__main__":
    sys.exit(main())
