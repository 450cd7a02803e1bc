"""What the start-up does to the paper's run: "rest" against starts consistent with (10).

The multistep formulas need z(t₋₁…t₋₃) and the backward difference l_d(t₋₁…t₋₃); the paper does
not say where they come from. :data:`STARTS` ("rest", the default; "euler"; z and l_d at t₋₁…t₋₃
from (10) integrated backward, :func:`fltve_lab.run.reference.continuous_history`) are compared at
ι = 0.1 and 0.01 s, with the paper's slacks and with slacks consistent with the band; the convergence
of q_ι(2 s) to (10) at λ = 10/s as ι halves shows which part of "rest" makes the joints converge at
first order only. :func:`startup_section` says each in full.
"""

from __future__ import annotations

import numpy as np

from fltve_lab.experiments.common import Progress, consistent_slack0
from fltve_lab.run.reference import continuous_history, continuous_reference
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.results import RunResult
from fltve_lab.run.simulate import simulate

__all__ = ["STARTUP_DTS", "STARTS", "startup_study", "startup_section"]

STARTUP_DTS = (0.1, 0.01)
STARTS = ("rest", "euler", "history of (10)")
CONVERGENCE_DTS = (0.01, 0.005, 0.0025)
CONVERGENCE_LAM = 10.0
CONVERGENCE_TIME = 2.0

def _run(config: RunConfig, start: str, robot: Robot) -> RunResult:
    if start == "euler":
        return simulate(config.with_(startup="euler"), robot=robot)
    if start == "history of (10)":
        return simulate(config, robot=robot, history=continuous_history(config, robot=robot))
    return simulate(config, robot=robot)


def startup_study(robot: Robot, duration: float, progress: Progress | None = None) -> dict:
    """Worst margin and steady error per start, ι and slack start; convergence ratios per halving."""
    description = "start-up study"
    consistent = consistent_slack0(RunConfig().width_deg)  # the paper's band, ±15°
    cases = [(dt, slack0, start) for dt in STARTUP_DTS for slack0 in (1.0, consistent) for start in STARTS]
    total = len(cases) + 3
    if progress is not None:
        progress(description, 0, total)
    table = []
    for done, (dt, slack0, start) in enumerate(cases, 1):
        result = _run(RunConfig(dt=dt, duration=duration, slack0=slack0), start, robot)
        table.append({
            "dt": dt, "slack0": slack0, "start": start,
            "max_limit_violation": result.metrics.max_limit_violation,
            "steady_error_median": result.metrics.steady_error_median,
            "max_posture_drift": result.metrics.max_posture_drift,
        })
        if progress is not None:
            progress(description, done, total)
    config = RunConfig(duration=CONVERGENCE_TIME)
    q_ref = continuous_reference(config, np.array([CONVERGENCE_TIME]), lam=CONVERGENCE_LAM, robot=robot)[-1, :6]
    convergence = {}
    for index, mode in enumerate(("rest", "rest with exact l̇_d", "history of (10)"), 1):
        sizes = []
        for dt in CONVERGENCE_DTS:
            run_config = config.with_(dt=dt, gain=CONVERGENCE_LAM * dt)
            history = None
            if mode != "rest":
                states, targets = continuous_history(run_config, robot=robot)
                history = (None, targets) if mode == "rest with exact l̇_d" else (states, targets)
            q = simulate(run_config, robot=robot, history=history).q[-1]
            sizes.append(float(np.linalg.norm(q - q_ref)))
        convergence[mode] = {"offsets": sizes, "ratio_per_halving": [a / b for a, b in zip(sizes[:-1], sizes[1:])]}
        if progress is not None:
            progress(description, len(cases) + index, total)
    return {"duration": duration, "consistent_slack0": consistent, "table": table, "convergence": convergence,
            "convergence_dts": list(CONVERGENCE_DTS), "convergence_lam": CONVERGENCE_LAM}


def lookup(study: dict, dt: float, start: str, consistent: bool = False) -> dict:
    """The row of ``study["table"]`` for ι, start and slack start."""
    slack0 = study["consistent_slack0"] if consistent else 1.0
    return next(r for r in study["table"] if r["dt"] == dt and r["start"] == start and r["slack0"] == slack0)


def startup_section(study: dict) -> list[str]:
    """The report's start-up section: the table at both ι, the verdict at each, the convergence."""
    lines = [
        "## Start-up (unstated in the paper)",
        "",
        "The multistep formulas need z(t₋₁), z(t₋₂), z(t₋₃) and the backward difference needs three past samples of "
        "l_d. Every other run here uses the **rest** start-up: the missing z samples repeat z(t₀), and l̇_d(t_k) is 0 "
        "at k = 0, then the first- and second-order backward differences until four samples exist. Compared with "
        "**euler** (Euler steps until the history is full) and **history of (10)** (z and l_d at t₋₁…t₋₃ from the "
        "continuous solution (10) integrated backward, the four-point difference from the first step), on the "
        f"paper's {study['duration']:g} s run, with γ(t₀) = θ(t₀) = 1 (paper) and with slacks consistent with the band "
        f"(γ(t₀) = θ(t₀) = {study['consistent_slack0']:.3f}):",
        "",
        "| ι (s) | slacks | start | max limit violation (rad) | steady median (m) | posture drift (rad) |",
        "|---|---|---|---|---|---|",
    ]
    for row in study["table"]:
        slacks = "paper (1)" if row["slack0"] == 1.0 else "consistent"
        lines.append(
            f"| {row['dt']:g} | {slacks} | {row['start']} | {row['max_limit_violation']:+.2e} | "
            f"{row['steady_error_median']:.2e} | {row['max_posture_drift']:.1e} |"
        )
    fine = [lookup(study, 0.01, s)["max_limit_violation"] for s in STARTS]
    coarse_rest = lookup(study, 0.1, "rest")["max_limit_violation"]
    coarse_others = [lookup(study, 0.1, s)["max_limit_violation"] for s in STARTS[1:]]
    consistent_rest = lookup(study, 0.1, "rest", True)["max_limit_violation"]
    conv = study["convergence"]
    ratios = {k: ", ".join(f"{r:.2f}" for r in v["ratio_per_halving"]) for k, v in conv.items()}
    spread = max(fine) - min(fine)
    fine_same = all(v <= 0 for v in fine) or all(v > 0 for v in fine)
    flips = coarse_rest > 0 and all(v <= 0 for v in coarse_others)
    lines += [
        "",
        f"- **ι = 0.01 s**: margins {', '.join(f'{v:+.2e}' for v in fine)} rad (spread {spread:.0e} rad between starts); "
        + ("the start-up does not matter and the claim that results do not depend on it **holds** here."
           if fine_same else "the start-up decides whether the band holds: the claim **does not hold** here."),
        f"- **ι = 0.1 s**: rest {'leaves' if coarse_rest > 0 else 'keeps'} the band ({coarse_rest:+.1e} rad; "
        f"{consistent_rest:+.1e} with consistent slacks), euler and the history of (10) give "
        f"{', '.join(f'{v:+.1e}' for v in coarse_others)} rad. "
        + ("The verdict flips: the steady error is the same, but whether the band holds depends on the start, so the "
           "claim **does not hold** for the limits at ι = 0.1 s; the overshoot is the start-up's, not the "
           "discretisation's." if flips else "The start-up does not decide the band here."),
        "",
        f"The start-up also leaves a trace in the joints. At λ = {study['convergence_lam']:g}/s the distance "
        f"‖q_ι(2 s) − q(2 s)‖ to (10) shrinks per halving of ι (ι = {', '.join(f'{d:g}' for d in study['convergence_dts'])} s) "
        f"by {ratios['rest']} with the rest start (first order), by {ratios['rest with exact l̇_d']} when l̇_d is exact "
        f"from the first step but z(t₀) is still repeated (still first order), and by {ratios['history of (10)']} from the "
        "history of (10) (third order, as formula (11) promises). So the repeated history alone causes the "
        "first-order offset, not the unknown l̇_d(t₀): repeating z(t₀) while ż(t₀) ≠ 0 puts an O(ι) error into the "
        "first steps, and its part along the arm's self-motion (which no layer corrects) stays. The tracking error "
        "is unaffected.",
        "",
    ]
    return lines
