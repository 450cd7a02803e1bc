"""QP backends of QP-based IK compared on the same QPs: speed and accuracy (why daqp is the default).

On the paper's experiment (planar6, ι = 0.01 s, h = 0.1, band ±15°, posture as a hard equality,
μ = the default damping) one daqp-driven run is recorded; every ``--every``-th step its QP (pink's
``build_ik``) is solved again by each backend through qpsolvers with the tolerances of
``BACKEND_TOLERANCES``. Printed per backend: the median solve time (µs, qpsolvers call alone), the
worst disagreement with daqp on Δq (rad), the worst bound violation max(G Δq − h) and equality
residual |A Δq − b|; then the median whole-step time of each backend's controller and its run's
steady error (the two runs' self-motions part slowly, so only per-step agreement is asserted in
the tests).

Usage: ``python benchmarks/bench_qp_backends.py [--steps 4000] [--every 20]``. A measurement, not
a test: rerun on an idle machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import qpsolvers

from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.control.qp_ik import BACKEND_TOLERANCES, DEFAULT_DAMPING, QP_BACKENDS, QpIkController
from fltve_lab.model.robots import load_robot
from fltve_lab.model.tasks import PostureTask


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000, help="steps of the recorded run (ι = 0.01 s)")
    parser.add_argument("--every", type=int, default=20, help="re-solve every N-th step's QP with each backend")
    args = parser.parse_args()

    robot = load_robot("planar6")
    q0, kinematics = robot.q0, robot.kinematics
    band = ConstantBand(q0, np.deg2rad(15.0))
    path = PaperPath(kinematics.position(q0))

    def make(backend: str) -> QpIkController:
        return QpIkController(kinematics, q0, dt=0.01, gain=0.1, limits=band, task=PostureTask(), qp_backend=backend)

    recorder = make("daqp")
    solve_us = {b: [] for b in QP_BACKENDS}
    disagreement = {b: 0.0 for b in QP_BACKENDS}
    violation = {b: -np.inf for b in QP_BACKENDS}
    residual = {b: 0.0 for b in QP_BACKENDS}
    for k in range(args.steps):
        target = path.position(k * 0.01)
        if k % args.every == 0:
            problem = recorder.next_problem(target)
            solutions = {}
            for backend in QP_BACKENDS:
                started = time.perf_counter()
                solution = qpsolvers.solve_problem(problem, backend, **BACKEND_TOLERANCES[backend])
                solve_us[backend].append((time.perf_counter() - started) * 1e6)
                solutions[backend] = solution.x
                violation[backend] = max(violation[backend], float(np.max(problem.G @ solution.x - problem.h)))
                residual[backend] = max(residual[backend], float(np.max(np.abs(problem.A @ solution.x - problem.b))))
            for backend in QP_BACKENDS:
                disagreement[backend] = max(disagreement[backend], float(np.max(np.abs(solutions[backend] - solutions["daqp"]))))
        recorder.step(target)

    step_us, steady = {}, {}
    for backend in QP_BACKENDS:
        controller = make(backend)
        times, errors = [], []
        for k in range(args.steps):
            target = path.position(k * 0.01)
            started = time.perf_counter()
            q = controller.step(target)
            times.append(time.perf_counter() - started)
            errors.append(np.linalg.norm(kinematics.position(q) - path.position((k + 1) * 0.01)))
        step_us[backend] = float(np.median(times[10:]) * 1e6)
        steady[backend] = float(np.median(errors[len(errors) // 2 :]))

    print(f"QP backends on the paper's experiment (planar6, ι = 0.01 s, posture equality, μ = {DEFAULT_DAMPING:g}), "
          f"{len(solve_us['daqp'])} QPs")
    header = f"{'backend':<8} | {'solve µs':>8} | {'step µs':>7} | {'max |Δq − Δq_daqp|':>18} | {'max(GΔq − h)':>12} | {'max |AΔq − b|':>13} | {'steady error':>12}"
    print(header)
    print("-" * len(header))
    for backend in QP_BACKENDS:
        print(
            f"{backend:<8} | {np.median(solve_us[backend]):8.1f} | {step_us[backend]:7.1f} | {disagreement[backend]:18.1e} | "
            f"{violation[backend]:12.1e} | {residual[backend]:13.1e} | {steady[backend]:12.3e}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
