"""Benchmarks of issue 4, in one run on one machine: controller steps, reproduce, sweep throughput.

Prints (medians of per-step wall times, µs):

* FLTVE (18) on planarN, N = 6, 12, 25, 50, posture on, constant band ±15°, the paper's path:
  solver="pinv" (the literal pinv of W per step), the printed step (fltve_lab.model.literal), fast (numba, one ``step`` call) —
  and ratios; and the whole-run compiled loop of ``simulate()`` (µs per step of the loop);
* the conventional controller (19): the printed step (pinv of J) and fast;
* QP-based IK on pink (:mod:`fltve_lab.control.qp_ik`), same arm, band, posture and path: one
  ``controller.step`` with the daqp and with the proxqp backend (QP build + solve + checks);
* ``fltve-lab reproduce`` wall time (a subprocess, warm numba cache, best of ``--reproduce-runs``);
* sweep throughput in configuration-steps per second (compiled, all cores, best of ``--sweep-runs``,
  with the CPU time per configuration-step);
* ``fltve-lab run --json``'s ``step_us``;
* the goals of issue 4 as a table: goal, measured, met.

Usage: ``python benchmarks/bench_step.py [--steps 2000] [--skip-reproduce] [--json FILE]``.

These are measurements, not tests: on a shared machine rerun when it is idle. The load average is
printed before and after; best-of-N is used for the short whole-program figures (reproduce,
sweep) because another process can only make them slower. Note that OPENBLAS_CORETYPE, if set,
changes numpy's BLAS kernels (and so the numpy columns); the fast path does not call BLAS.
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

from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.run.compiled_runs import warmup
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.literal import LiteralStep
from fltve_lab.model.paths import PaperPath
from fltve_lab.control.qp_ik import QpIkController
from fltve_lab.model.robots import load_robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.run.sweep import run_sweep
from fltve_lab.model.tasks import PostureTask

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

    def fltve(solver):
        return FltveController(kinematics, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask(), solver=solver)

    def conventional():
        return ConventionalController(kinematics, q0, dt=0.01, gain=0.1)

    def qp(backend):
        return QpIkController(kinematics, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask(), qp_backend=backend)

    return path, {
        "qp_daqp": lambda: qp("daqp"),
        "qp_proxqp": lambda: qp("proxqp"),
        "fltve_pinv": lambda: fltve("pinv"),
        "fltve_literal": lambda: LiteralStep(fltve("structured")),
        "fltve_fast": lambda: fltve("structured"),
        "conventional_literal": lambda: LiteralStep(conventional()),
        "conventional_fast": lambda: conventional(),
    }


def bench_steps(steps: int) -> dict:
    """Per-step medians (µs) of every controller variant, and simulate()'s compiled loop, per n."""
    results = {}
    for n in SIZES:
        path, makers = controllers_for(n)
        targets = np.array([path.position(k * 0.01) for k in range(steps)])
        row = {}
        for name, make in makers.items():
            # the slow literal path needs fewer samples for a stable median
            count = steps if "fast" in name else max(200, steps // 5)
            row[name] = step_median_us(make(), targets[:count])
        row["fltve_simulate_loop"] = simulate_loop_us(n)
        results[n] = row
    return results


def simulate_loop_us(n: int, repeats: int = 5) -> float:
    """simulate()'s compiled whole-run loop, µs per step (its step_us: loop wall / K), best of repeats."""
    config = RunConfig(robot=f"planar{n}", duration=20.0, path_scale=n / 6.0)
    robot = load_robot(config.robot)
    return min(simulate(config, robot=robot).step_us for _ in range(repeats))


def bench_reproduce(runs: int) -> float | None:
    """Best wall time of ``fltve-lab reproduce`` (full mode) over ``runs`` subprocesses, seconds."""
    best = None
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as out:
            command = [sys.executable, "-m", "fltve_lab.cli", "reproduce", "--out", out]
            started = time.perf_counter()
            completed = subprocess.run(command, capture_output=True, text=True)
            wall = time.perf_counter() - started
        if completed.returncode != 0:
            print("reproduce failed:", completed.stderr.strip().splitlines()[-1:] or completed.returncode, file=sys.stderr)
            return None
        best = wall if best is None else min(best, wall)
    return best


def bench_sweep(runs: int) -> dict:
    """Throughput of the 32-cell sweep of the paper's 80 s run (compiled, all cores), best of ``runs``."""
    run_sweep(RunConfig(duration=0.5), gains=(0.1,), widths_deg=(15.0,), postures=(True,), figures=False)  # warm
    best = None
    for _ in range(runs):
        cpu = time.process_time()
        result = run_sweep(
            RunConfig(), gains=(0.05, 0.1, 0.15, 0.2), widths_deg=(10.0, 15.0, 20.0, 30.0), postures=(True, False),
            figures=False,
        )
        cpu = time.process_time() - cpu
        if best is None or result.throughput > best["throughput"]:
            best = {
                "cells": len(result.cells),
                "configuration_steps": result.configuration_steps,
                "wall_s": result.wall_s,
                "throughput": result.throughput,
                "cpu_us_per_step": cpu / result.configuration_steps * 1e6,
                "cells_through_simulate": sum(cell.engine == "simulate" for cell in result.cells),
            }
    return best


def bench_run_json() -> float | None:
    """``step_us`` reported by ``fltve-lab run --json`` (default settings), µs."""
    completed = subprocess.run([sys.executable, "-m", "fltve_lab.cli", "run", "--json"], capture_output=True, text=True)
    if completed.returncode != 0:
        return None
    return float(json.loads(completed.stdout)["step_us"])


def cpu_counters() -> tuple[float, float] | None:
    """(busy CPU seconds of the whole machine, of this process and its children), or None off Linux.

    The load average lags by minutes; the busy time of *other* processes over the benchmark
    (machine busy − ours) says whether it shared the cores.
    """
    try:
        with open("/proc/stat") as handle:
            fields = [float(v) for v in handle.readline().split()[1:]]
    except OSError:
        return None
    ticks = os.sysconf("SC_CLK_TCK")
    busy = (sum(fields[:8]) - fields[3] - fields[4]) / ticks  # all but idle and iowait
    own = os.times()
    return busy, own.user + own.system + own.children_user + own.children_system


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000, help="steps per fast measurement (median)")
    parser.add_argument("--skip-reproduce", action="store_true", help="do not time `fltve-lab reproduce`")
    parser.add_argument("--reproduce-runs", type=int, default=2, help="reproduce subprocesses (best is reported)")
    parser.add_argument("--sweep-runs", type=int, default=5, help="sweeps (best throughput is reported)")
    parser.add_argument("--json", type=str, default=None, help="also write the figures to this JSON file")
    args = parser.parse_args()

    load_before = os.getloadavg()
    counters_before, wall_before = cpu_counters(), time.perf_counter()
    print(
        f"machine: {os.cpu_count()} CPUs, load average {load_before[0]:.2f} / {load_before[1]:.2f} / {load_before[2]:.2f} "
        f"(1/5/15 min); OPENBLAS_CORETYPE={os.environ.get('OPENBLAS_CORETYPE', '(unset)')}"
    )
    print(f"numba warm-up (compile or load from cache): {warmup():.2f} s")
    steps = bench_steps(args.steps)
    print()
    header = (
        f"{'n':>3} | {'pinv':>8} | {'literal':>9} | {'fast':>6} | {'sim loop':>8} | {'pinv/fast':>9} | "
        f"{'conv lit':>8} | {'conv fast':>9} | {'conv lit/fast':>13}"
    )
    print("FLTVE (18) and conventional (19) step, median µs (planarN, posture on, paper path)")
    print("  fast = one compiled controller.step call; sim loop = simulate()'s whole-run compiled loop;")
    print("  pinv = solver='pinv' (compiled ν̃ and update, numpy's pinv of W); literal = fltve_lab.model.literal (the reference)")
    print(header)
    print("-" * len(header))
    for n, row in steps.items():
        print(
            f"{n:>3} | {row['fltve_pinv']:8.1f} | {row['fltve_literal']:9.1f} | {row['fltve_fast']:6.2f} | "
            f"{row['fltve_simulate_loop']:8.2f} | {row['fltve_pinv'] / row['fltve_fast']:8.0f}× | "
            f"{row['conventional_literal']:8.1f} | {row['conventional_fast']:9.2f} | "
            f"{row['conventional_literal'] / row['conventional_fast']:12.0f}×"
        )
    print()
    print("QP-based IK (pink) step, median µs, same settings; next to FLTVE (18) and conventional (19) fast steps")
    qp_header = f"{'n':>3} | {'QP daqp':>8} | {'QP proxqp':>9} | {'FLTVE fast':>10} | {'conv fast':>9} | {'daqp/FLTVE':>10}"
    print(qp_header)
    print("-" * len(qp_header))
    for n, row in steps.items():
        print(
            f"{n:>3} | {row['qp_daqp']:8.1f} | {row['qp_proxqp']:9.1f} | {row['fltve_fast']:10.2f} | "
            f"{row['conventional_fast']:9.2f} | {row['qp_daqp'] / row['fltve_fast']:9.0f}×"
        )
    scaling = steps[50]["fltve_fast"] / steps[6]["fltve_fast"]
    pinv_scaling = steps[50]["fltve_pinv"] / steps[6]["fltve_pinv"]
    loop_scaling = steps[50]["fltve_simulate_loop"] / steps[6]["fltve_simulate_loop"]
    print(f"n=50 / n=6: fast {scaling:.2f}×, simulate loop {loop_scaling:.2f}×, literal pinv {pinv_scaling:.1f}×")

    sweep = bench_sweep(args.sweep_runs)
    print()
    print(
        f"sweep: {sweep['cells']} cells × 80 s at ι = 0.01 s, {sweep['configuration_steps']} configuration-steps in "
        f"{sweep['wall_s']:.3f} s = {sweep['throughput']:.3g} configuration-steps/s (best of {args.sweep_runs}; "
        f"{sweep['cpu_us_per_step']:.2f} µs CPU per configuration-step; "
        f"{sweep['cells_through_simulate']} diverged or uncompiled cells re-run through simulate)"
    )
    run_step_us = bench_run_json()
    if run_step_us is not None:
        print(f"fltve-lab run --json: step_us = {run_step_us:.2f} µs (simulate()'s compiled loop)")
    reproduce = None if args.skip_reproduce else bench_reproduce(args.reproduce_runs)
    if reproduce is not None:
        print(f"fltve-lab reproduce (subprocess, warm cache, figures included, best of {args.reproduce_runs}): {reproduce:.1f} s")

    speedup = steps[6]["fltve_pinv"] / steps[6]["fltve_fast"]
    goals = [
        ("FLTVE planar6 step ≥ 20× faster than literal pinv", f"{speedup:.0f}×", speedup >= 20),
        ("FLTVE planar6 step ~10 µs or less", f"{steps[6]['fltve_fast']:.2f} µs", steps[6]["fltve_fast"] <= 10),
        ("n = 50 at most 4× the cost of n = 6", f"{scaling:.2f}×", scaling <= 4),
        ("sweep ≥ 1e6 configuration-steps/s (2 cores)", f"{sweep['throughput']:.3g}/s", sweep["throughput"] >= 1e6),
    ]
    if reproduce is not None:
        goals.append(("fltve-lab reproduce ≤ 15 s (figures included)", f"{reproduce:.1f} s", reproduce <= 15))
    if run_step_us is not None:
        goals.append(("run --json step_us from the fast path", f"{run_step_us:.2f} µs", run_step_us <= 10))
    load_after = os.getloadavg()
    print()
    width = max(len(label) for label, _, _ in goals)
    print(f"{'goal (issue 4)':<{width}} | {'measured':>12} | met?")
    print(f"{'-' * width}-|-{'-' * 12}-|------")
    for label, value, met in goals:
        print(f"{label:<{width}} | {value:>12} | {'yes' if met else 'NO'}")
    print(f"load average during the run: {load_before[0]:.2f} before, {load_after[0]:.2f} after (1 min)")
    counters_after = cpu_counters()
    others = None
    if counters_before is not None and counters_after is not None:
        elapsed = time.perf_counter() - wall_before
        others = max(0.0, (counters_after[0] - counters_before[0]) - (counters_after[1] - counters_before[1])) / elapsed
        print(f"other processes used {others:.2f} of the {os.cpu_count()} CPUs on average over the {elapsed:.0f} s run")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(
                {
                    "steps_us": steps, "sweep": sweep, "reproduce_s": reproduce, "run_json_step_us": run_step_us,
                    "load": [load_before[0], load_after[0]], "other_cpus": others,
                    "goals": [{"goal": label, "measured": value, "met": met} for label, value, met in goals],
                },
                handle, indent=2,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
