"""Benchmarks of issue 4, in one run on one machine: controller steps, reproduce, sweep throughput.

Prints (medians of per-step wall times, µs):

* FLTVE (18) on planarN, N = 6, 12, 25, 50, posture on, constant band ±15°, the paper's path:
  literal pinv (numpy), structured Schur complement (numpy), fast (numba) — and ratios;
* the conventional controller (19): numpy (lstsq) and fast;
* ``fltve-lab reproduce`` wall time (a subprocess, warm numba cache);
* sweep throughput in configuration-steps per second (compiled, all cores);
* the goals of issue 4 with met / missed.

Usage: ``python benchmarks/bench_step.py [--steps 2000] [--skip-reproduce] [--json FILE]``.

These are measurements, not tests: on a shared machine rerun when it is idle (``uptime``). Note
that OPENBLAS_CORETYPE, if set, changes numpy's BLAS kernels (and so the numpy columns); the fast
path does not call BLAS in its steps.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from fltve_lab.controllers import ConventionalController, FltveController
from fltve_lab.fast import warmup
from fltve_lab.limits import ConstantBand
from fltve_lab.paths import PaperPath
from fltve_lab.robots import load_robot
from fltve_lab.simulate import RunConfig
from fltve_lab.sweep import run_sweep
from fltve_lab.tasks import PostureTask

SIZES = (6, 12, 25, 50)


def step_median_us(controller, targets) -> float:
    """Median wall time of controller.step over the targets, µs (first 10 steps excluded)."""
    clock = time.perf_counter
    times = np.empty(len(targets))
    for k, target in enumerate(targets):
        started = clock()
        controller.step(target)
        times[k] = clock() - started
    return float(np.median(times[10:]) * 1e6)


def controllers_for(n: int):
    robot = load_robot(f"planar{n}")
    q0 = robot.q0
    kinematics = robot.kinematics
    band = ConstantBand(q0, np.deg2rad(15.0))
    path = PaperPath(kinematics.position(q0), scale=n / 6.0)

    def fltve(solver, backend):
        return FltveController(kinematics, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask(), solver=solver, backend=backend)

    def conventional(backend):
        return ConventionalController(kinematics, q0, dt=0.01, gain=0.1, backend=backend)

    return path, {
        "fltve_pinv": lambda: fltve("pinv", "numpy"),
        "fltve_structured_numpy": lambda: fltve("structured", "numpy"),
        "fltve_fast": lambda: fltve("structured", "fast"),
        "conventional_numpy": lambda: conventional("numpy"),
        "conventional_fast": lambda: conventional("fast"),
    }


def bench_steps(steps: int) -> dict:
    results = {}
    for n in SIZES:
        path, makers = controllers_for(n)
        targets = np.array([path.position(k * 0.01) for k in range(steps)])
        row = {}
        for name, make in makers.items():
            # the slow literal path needs fewer samples for a stable median
            count = steps if "fast" in name else max(200, steps // 5)
            row[name] = step_median_us(make(), targets[:count])
        results[n] = row
    return results


def bench_reproduce() -> float | None:
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-m", "fltve_lab.cli", "reproduce", "--out", out]
        started = time.perf_counter()
        completed = subprocess.run(command, capture_output=True, text=True)
        wall = time.perf_counter() - started
    if completed.returncode != 0:
        print("reproduce failed:", completed.stderr.strip().splitlines()[-1:] or completed.returncode, file=sys.stderr)
        return None
    return wall


def bench_sweep() -> dict:
    run_sweep(RunConfig(duration=0.5), gains=(0.1,), widths_deg=(15.0,), postures=(True,), figures=False)  # warm
    result = run_sweep(
        RunConfig(), gains=(0.05, 0.1, 0.15, 0.2), widths_deg=(10.0, 15.0, 20.0, 30.0), postures=(True, False), figures=False
    )
    return {
        "cells": len(result.cells),
        "configuration_steps": result.configuration_steps,
        "wall_s": result.wall_s,
        "throughput": result.throughput,
        "cells_through_simulate": sum(cell.engine == "simulate" for cell in result.cells),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per fast measurement (median)")
    parser.add_argument("--skip-reproduce", action="store_true", help="do not time `fltve-lab reproduce`")
    parser.add_argument("--json", type=str, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args()

    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}; OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}")
    print(f"numba warm-up (compile or load from cache): {warmup():.2f} s")
    steps = bench_steps(args.steps)
    print()
    header = f"{'n':>3} | {'pinv':>9} | {'struct np':>9} | {'fast':>7} | {'pinv/fast':>9} | {'conv np':>8} | {'conv fast':>9} | {'conv np/fast':>12}"
    print("FLTVE (18) and conventional (19) step, median µs (planarN, posture on, paper path)")
    print(header)
    print("-" * len(header))
    for n, row in steps.items():
        print(
            f"{n:>3} | {row['fltve_pinv']:9.1f} | {row['fltve_structured_numpy']:9.1f} | {row['fltve_fast']:7.2f} | "
            f"{row['fltve_pinv'] / row['fltve_fast']:8.0f}× | {row['conventional_numpy']:8.1f} | {row['conventional_fast']:9.2f} | "
            f"{row['conventional_numpy'] / row['conventional_fast']:11.0f}×"
        )
    scaling = steps[50]["fltve_fast"] / steps[6]["fltve_fast"]
    pinv_scaling = steps[50]["fltve_pinv"] / steps[6]["fltve_pinv"]
    print(f"fast n=50 / n=6: {scaling:.2f}× (literal pinv: {pinv_scaling:.1f}×)")

    sweep = bench_sweep()
    print()
    print(
        f"sweep: {sweep['cells']} cells × 80 s at ι = 0.01 s, {sweep['configuration_steps']} configuration-steps in "
        f"{sweep['wall_s']:.2f} s = {sweep['throughput']:.3g} configuration-steps/s "
        f"({sweep['cells_through_simulate']} diverged or uncompiled cells re-run through simulate)"
    )
    reproduce = None if args.skip_reproduce else bench_reproduce()
    if reproduce is not None:
        print(f"fltve-lab reproduce (subprocess, warm cache, figures included): {reproduce:.1f} s")

    speedup = steps[6]["fltve_pinv"] / steps[6]["fltve_fast"]
    goals = [
        ("FLTVE planar6 step ≥ 20× faster than literal pinv", speedup >= 20, f"{speedup:.0f}×, {steps[6]['fltve_fast']:.2f} µs"),
        ("FLTVE planar6 step ~10 µs or less", steps[6]["fltve_fast"] <= 10, f"{steps[6]['fltve_fast']:.2f} µs"),
        ("n = 50 at most 4× the cost of n = 6", scaling <= 4, f"{scaling:.2f}×"),
        ("sweep ≥ 1e6 configuration-steps/s", sweep["throughput"] >= 1e6, f"{sweep['throughput']:.3g}/s"),
    ]
    if reproduce is not None:
        goals.append(("reproduce within 15 s", reproduce <= 15, f"{reproduce:.1f} s"))
    print()
    for label, met, value in goals:
        print(f"[{'met' if met else 'MISSED'}] {label}: {value}")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump({"steps_us": steps, "sweep": sweep, "reproduce_s": reproduce, "load": os.getloadavg()[0]}, handle, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
