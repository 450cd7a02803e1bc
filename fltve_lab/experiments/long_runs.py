"""Long runs on the paper's path: is FLTVE's self-motion repeatable, and the remedy.

The paper runs 80 s; its path repeats every P = 48 s. FLTVE (18) runs :data:`CYCLES` periods on the
paper's settings (ι = 0.01 s, h = 0.1, band ±15°, posture on) with the paper's minimum-norm step
(home gain c = 0) and with the repeatable variant ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0],
c = :data:`HOME_GAIN`: the repetitive-motion-planning criterion, minimise ½‖q̇ + c (q − q(t₀))‖² subject
to the equality rows (Y. Zhang, D. Guo, B. Cai, K. Chen, "Remedy scheme and theoretical analysis of
joint-angle drift phenomenon for redundant robot manipulators", Robotics and Computer-Integrated
Manufacturing, 2011; the drift of pseudoinverse control itself: Klein and Huang, IEEE SMC, 1983).
The pull acts only within the solution set of W ż = ν, so tracking, limits and posture are solved
exactly as before. Per cycle: :func:`fltve_lab.run.cycles.per_cycle`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fltve_lab.experiments.common import Progress, forward
from fltve_lab.run.cycles import per_cycle
from fltve_lab.model.paths import PAPER_PATH_PERIOD
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.results import RunResult
from fltve_lab.run.simulate import simulate

__all__ = ["CYCLES", "HOME_GAIN", "long_run_configs", "long_run_study", "long_run_section", "plot_long_runs"]

CYCLES = 20
"""Periods of the paper's path per long run: 20 × 48 s = 960 s, 96 000 steps at ι = 0.01 s."""

HOME_GAIN = 0.1
"""c in 1/s of the repeatable variant in the study (a tenth of λ = 10/s: slow beside the tracking)."""

def long_run_configs(cycles: int = CYCLES) -> dict[str, RunConfig]:
    """The two long runs: the paper's scheme and the repeatable variant, keyed for ReproduceResult.runs."""
    duration = cycles * PAPER_PATH_PERIOD
    return {
        "long/paper": RunConfig(duration=duration),
        f"long/home_gain={HOME_GAIN:g}": RunConfig(duration=duration, home_gain=HOME_GAIN),
    }


def _first_outside(margins: np.ndarray) -> int | None:
    outside = np.nonzero(margins > 0)[0]
    return int(outside[0] + 1) if outside.size else None


def long_run_study(
    robot: Robot, progress: Progress | None = None, cycles: int = CYCLES
) -> tuple[dict[str, RunResult], dict]:
    """Run both long runs; return them and the per-cycle summary (for results.json and the report)."""
    runs: dict[str, RunResult] = {}
    configs = long_run_configs(cycles)
    paper = configs["long/paper"]
    summary: dict = {"period_s": PAPER_PATH_PERIOD, "cycles": cycles, "dt": paper.dt, "gain": paper.gain,
                     "home_gain": HOME_GAIN, "schemes": {}}
    for key, config in configs.items():
        label = "long run, paper's step" if config.home_gain == 0 else f"long run, home gain {config.home_gain:g}/s"
        result = simulate(config, robot=robot, progress=forward(progress, label))
        runs[key] = result
        figures = per_cycle(result.q, result.lower, result.upper, config.dt, PAPER_PATH_PERIOD)
        summary["schemes"][key] = {
            "home_gain": config.home_gain,
            "joint_change": figures.joint_change.tolist(),
            "worst_margin": figures.worst_margin.tolist(),
            "first_cycle_outside": _first_outside(figures.worst_margin),
            "cycle_change": result.cycles.cycle_change,
            "steady_error_median": result.metrics.steady_error_median,
            "max_limit_violation": result.metrics.max_limit_violation,
            "max_posture_drift": result.metrics.max_posture_drift,
            "failure": result.failure,
        }
    return runs, summary


def plot_long_runs(summary: dict, destination: Path) -> Path:
    """Fig. 7: joint change and worst margin per cycle, paper's step against the home gain."""
    figure = Figure(figsize=(11, 4.6))
    left, right = figure.subplots(1, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.13, top=0.84, wspace=0.25)
    styles = {0.0: dict(color="tab:blue", marker="o", label="paper's minimum-norm step (c = 0)")}
    for key, item in summary["schemes"].items():
        style = styles.get(item["home_gain"], dict(color="tab:green", marker="s",
                                                   label=f"repeatable variant, c = {item['home_gain']:g}/s"))
        cycles = np.arange(1, len(item["joint_change"]) + 1)
        left.semilogy(cycles, item["joint_change"], lw=1.5, ms=5, **style)
        margin = np.array(item["worst_margin"])
        right.plot(cycles, margin, lw=1.5, ms=5, **style)
    left.set(xlabel="cycle k (48 s each)", ylabel=r"$\|q(kP) - q((k-1)P)\|_\infty$ (rad)",
             title="joint change over each period")
    right.axhline(0.0, color="k", lw=0.8)
    right.set_yscale("symlog", linthresh=1e-8)
    right.set(xlabel="cycle k (48 s each)", ylabel=r"max over the cycle of max$(q - q^+, q^- - q)$ (rad)",
              title="worst margin per cycle (> 0: a joint left its band)")
    for axis in (left, right):
        axis.grid(True, alpha=0.3)
        axis.set_xticks(range(1, summary["cycles"] + 1, 2))
    right.legend(loc="center right", fontsize=8)
    figure.suptitle(
        f"Fig. 7: {summary['cycles']} periods of the paper's path (ι = {summary['dt']:g} s, h = {summary['gain']:g}, "
        "±15°, posture on)"
    )
    destination.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(destination, dpi=110)
    return destination


def _cycle_table(summary: dict) -> list[str]:
    schemes = list(summary["schemes"].values())
    names = ["paper" if s["home_gain"] == 0 else f"c = {s['home_gain']:g}/s" for s in schemes]
    header = "| cycle | " + " | ".join(f"{name}: joint change (rad) | worst margin (rad)" for name in names) + " |"
    lines = [header, "|---|" + "---|---|" * len(schemes)]
    for k in range(len(schemes[0]["joint_change"])):
        cells = []
        for s in schemes:
            margin = s["worst_margin"][k]
            cells.append(f"{s['joint_change'][k]:.2e} | {'**' if margin > 0 else ''}{margin:+.2e}{'**' if margin > 0 else ''}")
        lines.append(f"| {k + 1} | " + " | ".join(cells) + " |")
    return lines


def long_run_section(summary: dict, figure_name: str = "fig7_long_runs.png") -> list[str]:
    """The report's "Long runs" section: the table per cycle, the figure and what it shows."""
    paper, home = list(summary["schemes"].values())[:2]
    first = paper["first_cycle_outside"]
    lost = (f"its band holds for {first - 1} cycles and is lost in cycle {first} (worst margin "
            f"{paper['worst_margin'][first - 1]:+.1e} rad), by up to {max(paper['worst_margin']):+.1e} rad later"
            if first else "its band holds in every cycle")
    home_first = home["first_cycle_outside"]
    home_text = ("the band holds in all cycles" if home_first is None else f"the band is lost in cycle {home_first}")
    return [
        "## Long runs: repeatability of the self-motion (beyond the paper)",
        "",
        f"The paper runs 80 s; its path repeats every {summary['period_s']:g} s. FLTVE on the paper's settings for "
        f"{summary['cycles']} periods ({summary['cycles'] * summary['period_s']:g} s), with the paper's minimum-norm step and "
        f"with the repeatable variant ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0], c = {summary['home_gain']:g}/s "
        "(`--home-gain`; among the solutions of W ż = ν the one nearest a pull toward the start posture: the "
        "repetitive-motion-planning criterion ½‖q̇ + c (q − q(t₀))‖² of Zhang, Guo, Cai and Chen, 2011, the "
        "literature's remedy for this joint-angle drift). Per cycle k: ‖q(kP) − q((k−1)P)‖_∞ and the worst "
        "margin max(q − q⁺, q⁻ − q) over the cycle (bold: outside).",
        "",
        *_cycle_table(summary),
        "",
        f"![fig7]({figure_name})",
        "",
        f"With the paper's step the joints end {min(paper['joint_change']):.1e} … {max(paper['joint_change']):.1e} rad "
        f"elsewhere after every period: minimum-norm redundancy resolution is not repeatable (a closed path in task "
        f"space does not give a closed path in joint space), and {lost}. The tracking error stays "
        f"{paper['steady_error_median']:.1e} m and the joint sum {paper['max_posture_drift']:.0e} rad: tracking and "
        "posture are solved, the self-motion wanders until the band is lost. This is not a bug of the "
        "implementation but a property of the scheme the paper's 80 s do not reach.",
        "",
        f"With c = {home['home_gain']:g}/s {home_text} (worst margin per cycle settles at {home['worst_margin'][-1]:+.2e} rad; "
        f"closest of the run {home['max_limit_violation']:+.2e} rad, in cycle 1), the change per cycle falls "
        f"geometrically to {home['joint_change'][-1]:.1e} rad (the end-of-cycle posture settles to a fixed point), the "
        f"steady tracking error is {home['steady_error_median']:.1e} m and the joint sum drifts "
        f"{home['max_posture_drift']:.0e} rad: the pull acts only within the solution set of W ż = ν.",
        "",
    ]
