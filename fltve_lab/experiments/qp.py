"""`reproduce`'s section "FLTVE vs QP-based IK": the method engineers use, on the paper's experiment.

QP-based differential IK (:mod:`fltve_lab.control.qp_ik`, pink + daqp) runs the paper's Section V
experiment at ι = 0.1, 0.01, 0.001 s beside reproduce's FLTVE (18) and conventional (19) runs; per
algorithm and ι the section reports the steady error and its slope in ι, the worst limit margin, the
posture drift and the cost per step (``RunResult.step_us``), as measured on this machine in one run.

Expectation (stated before measuring): QP IK's step is first order (Euler), so at fixed h its
steady error shrinks like O(ι²), against O(ι⁴) for FLTVE; QP IK holds the band and the posture as
hard constraints. :func:`qp_section` states what was measured against that.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from fltve_lab.experiments.common import ALGORITHM_LABELS as LABELS, COLORS, FIGURE_NAMES, Progress, fit_order, forward, run_key
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.results import RunResult
from fltve_lab.run.simulate import simulate

__all__ = ["QP_ALGORITHMS", "QP_FIGURE", "qp_runs", "qp_summary", "plot_qp_comparison", "qp_section"]

QP_ALGORITHMS: tuple[str, ...] = ("fltve", "conventional", "qp")
QP_FIGURE = FIGURE_NAMES["fig8"]
EXPECTED_SLOPES = {"fltve": 4, "conventional": 4, "qp": 2}


def qp_runs(dts: tuple[float, ...], duration: float, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """QP IK on the paper's experiment at each ι (the same RunConfig as the paper's runs but the algorithm)."""
    runs = {}
    for dt in dts:
        config = RunConfig(algorithm="qp", dt=dt, duration=duration)
        runs[run_key("qp", dt)] = simulate(config, robot=robot, progress=forward(progress, f"{LABELS['qp']}, ι = {dt:g} s"))
    return runs


def qp_summary(runs: dict[str, RunResult], dts: tuple[float, ...]) -> dict:
    """The numbers of the section, per algorithm: lists over ``dts`` and the fitted slopes.

    Args:
        runs: reproduce's runs, with "fltve@ι", "conventional@ι" and "qp@ι" for every ι.
        dts: The sampling gaps, largest first.
    """
    summary: dict = {"dts": list(dts)}
    for algorithm in QP_ALGORITHMS:
        results = [runs[run_key(algorithm, dt)] for dt in dts]
        errors = [r.metrics.steady_error_median for r in results]
        summary[algorithm] = {
            "label": LABELS[algorithm],
            "steady_error_median": errors,
            "slope": fit_order(np.array(dts), np.array(errors)),
            "local_slopes": [
                float(np.log10(errors[i] / errors[i + 1]) / np.log10(dts[i] / dts[i + 1])) for i in range(len(dts) - 1)
            ],
            "expected_slope": EXPECTED_SLOPES[algorithm],
            "max_limit_violation": [r.metrics.max_limit_violation for r in results],
            "max_posture_drift": [r.metrics.max_posture_drift for r in results],
            "step_us": [r.step_us for r in results],
            "failure": [r.failure for r in results],
        }
    return summary


def plot_qp_comparison(runs: dict[str, RunResult], summary: dict, destination: Path, dt: float = 0.01) -> Path:
    """Fig. 8: (a) e_k at ι = ``dt``; (b) steady error against ι; (c) worst margin over time; (d) posture drift."""
    figure = Figure(figsize=(12, 8.5))
    (ax_error, ax_order), (ax_margin, ax_drift) = figure.subplots(2, 2)
    figure.subplots_adjust(left=0.07, right=0.99, bottom=0.07, top=0.91, wspace=0.22, hspace=0.32)
    for algorithm in QP_ALGORITHMS:
        result = runs[run_key(algorithm, dt)]
        color, label = COLORS[algorithm], LABELS[algorithm]
        every = slice(None, None, max(1, result.time.size // 4000))
        ax_error.semilogy(result.time[1:][every], np.maximum(result.errors[every], 1e-17), color=color, lw=0.9, label=label)
        margin = np.max(np.maximum(result.q - result.upper, result.lower - result.q), axis=1)
        ax_margin.plot(result.time[every], margin[every], color=color, lw=0.9, label=label)
        drift = np.abs(result.q.sum(axis=1) - result.q[0].sum())
        ax_drift.semilogy(result.time[every], np.maximum(drift[every], 1e-17), color=color, lw=0.9, label=label)
        item = summary[algorithm]
        ax_order.loglog(summary["dts"], item["steady_error_median"], "o-", color=color,
                        label=f"{label}: fitted slope {item['slope']:.2f}")
    dts = np.array(summary["dts"])
    for order, anchor in ((2, "qp"), (4, "fltve")):
        base = summary[anchor]["steady_error_median"][1]
        ax_order.loglog(dts, base * (dts / dts[1]) ** order * 0.3, color="0.4", ls=(0, (2, 2)), lw=1,
                        label=rf"guide $\propto \iota^{order}$")
    ax_margin.axhline(0.0, color="k", lw=0.8)
    ax_error.set(title=f"(a) tracking error, ι = {dt:g} s", xlabel="t (s)", ylabel=r"$e(t_{k+1})$ (m)")
    ax_order.set(title="(b) steady error against ι (h = 0.1 fixed)", xlabel=r"$\iota$ (s)", ylabel="steady median (m)")
    ax_order.set_xticks(dts, [f"{d:g}" for d in dts])
    ax_order.minorticks_off()
    ax_margin.set(title=f"(c) worst limit margin max(q − q⁺, q⁻ − q), ι = {dt:g} s (> 0: outside)",
                  xlabel="t (s)", ylabel="rad")
    ax_drift.set(title=f"(d) posture drift |Σq(t) − Σq(t₀)| (zeros at 1e-17), ι = {dt:g} s", xlabel="t (s)", ylabel="rad")
    for ax in (ax_error, ax_order, ax_margin, ax_drift):
        ax.legend(loc="best", fontsize=7)
        ax.grid(True, alpha=0.3)
    figure.suptitle("Fig. 8: FLTVE (18), conventional (19) and QP-based IK on the paper's experiment")
    figure.savefig(destination, dpi=120)
    return destination


def _verdicts(summary: dict) -> list[str]:
    """Sentences stating what was measured against the expectation."""
    qp, fltve = summary["qp"], summary["fltve"]
    dts = summary["dts"]
    lines = [
        f"- **Order in ι.** Expected O(ι²) for QP IK and O(ι⁴) for FLTVE at fixed h. Measured slopes: QP IK "
        f"{qp['slope']:.2f} (between neighbours {', '.join(f'{s:.2f}' for s in qp['local_slopes'])}), FLTVE "
        f"{fltve['slope']:.2f} ({', '.join(f'{s:.2f}' for s in fltve['local_slopes'])}). "
        + ("QP IK's error does scale as ι². " if abs(qp["slope"] - 2) < 0.3 else "QP IK's error does not scale as ι². ")
        + f"At ι = {dts[-1]:g} s QP IK's steady error is {qp['steady_error_median'][-1] / fltve['steady_error_median'][-1]:.2g}× "
        "FLTVE's.",
    ]
    qp_outside = [f"{d:g}" for d, v in zip(dts, qp["max_limit_violation"]) if v > 1e-12]
    fltve_outside = [f"{d:g}" for d, v in zip(dts, fltve["max_limit_violation"]) if v > 0]
    lines.append(
        "- **Band.** "
        + (f"QP IK holds the band as a hard constraint at every ι (worst margin {max(qp['max_limit_violation']):+.2e} rad: "
           "a joint rides on its bound, the constraint is active)"
           if not qp_outside else f"QP IK leaves the band at ι = {', '.join(qp_outside)} s "
           f"(worst {max(qp['max_limit_violation']):+.2e} rad)")
        + "; FLTVE "
        + (f"leaves it at ι = {', '.join(fltve_outside)} s (worst {max(fltve['max_limit_violation']):+.2e} rad)."
           if fltve_outside else f"stays inside at every ι (worst margin {max(fltve['max_limit_violation']):+.2e} rad).")
    )
    lines.append(
        f"- **Posture.** Worst joint-sum drift: QP IK {max(qp['max_posture_drift']):.1e} rad (hard equality "
        f"A(q − q(t₀)) = 0), FLTVE {max(fltve['max_posture_drift']):.1e} rad, conventional "
        f"{max(summary['conventional']['max_posture_drift']):.1e} rad (no layer 4)."
    )
    ratio = np.array(qp["step_us"]) / np.array(fltve["step_us"])
    lines.append(
        f"- **Cost.** QP IK takes {min(qp['step_us']):.0f}–{max(qp['step_us']):.0f} µs per step against FLTVE's "
        f"{min(fltve['step_us']):.1f}–{max(fltve['step_us']):.1f} µs ({ratio.min():.0f}–{ratio.max():.0f}×): pink builds "
        "the QP in Python each step, FLTVE's step is one compiled call."
    )
    return lines


def qp_section(summary: dict, figure_name: str = QP_FIGURE) -> list[str]:
    """Lines of report.md's section "FLTVE vs QP-based IK"."""
    dts = summary["dts"]
    lines = [
        "## FLTVE vs QP-based IK",
        "",
        "QP-based differential IK is what robotics software does today (pink on pinocchio, mink, Drake): each step "
        "solves min ½‖J Δq − r‖² + ½μ‖Δq‖² subject to the band on q + Δq and the posture A(q + Δq − q(t₀)) = 0, "
        "with the same tracking law r = ι l̇_d − h(f − l_d) as the FLTVE's first row, the same online l̇_d, h = 0.1, "
        "band and path (`--algorithm qp`, pink + daqp, μ = 1e-4). It is a one-step (Euler) method. One run per cell, "
        "this machine; µs/step is `step_us` (median).",
        "",
        "| algorithm | ι (s) | steady error (m) | slope (fit over ι) | worst limit margin (rad) | posture drift (rad) | µs/step |",
        "|---|---|---|---|---|---|---|",
    ]
    for algorithm in QP_ALGORITHMS:
        item = summary[algorithm]
        for i, dt in enumerate(dts):
            slope = f"**{item['slope']:.2f}** (expected {item['expected_slope']})" if i == 0 else ""
            failure = f" (stopped: {item['failure'][i]})" if item["failure"][i] else ""
            lines.append(
                f"| {item['label']} | {dt:g} | {item['steady_error_median'][i]:.2e}{failure} | {slope} | "
                f"{item['max_limit_violation'][i]:+.2e} | {item['max_posture_drift'][i]:.1e} | {item['step_us'][i]:.1f} |"
            )
    lines += ["", *_verdicts(summary), "", f"![fig8]({figure_name})", ""]
    return lines
