"""The paper's Section V experiment, rerun headless: Figs. 1–6, a claims table, results.json.

:func:`reproduce` runs FLTVE (18) and the conventional algorithm (19) on the six-link planar arm
with the paper's settings (q(t₀) as printed, γ(t₀) = θ(t₀) = 1, band q(t₀) ± π/12, h = 0.1, the
path as printed, 80 s) at ι = 0.1, 0.01 and 0.001 s, all through
:func:`fltve_lab.simulate.simulate`. It adds three cheap diagnostics that the claims depend on:

* sensitivity: both algorithms on the paper's path scaled by 1.1 (one period, 48 s at ι = 0.01 s),
  because on the path as printed the conventional algorithm never leaves the band;
* the ι = 0.1 s overshoot: the continuous solution (10) at the same λ = h/ι = 1/s
  (:mod:`fltve_lab.reference`), and FLTVE (18) started with slacks consistent with the band;
* start-up (:mod:`fltve_lab.startup_study`): FLTVE at ι = 0.1 and 0.01 s from the "rest", "euler"
  and a history of (10), and which part of "rest" makes the joints converge at first order;
* long runs (:mod:`fltve_lab.long_runs`, Fig. 7): 20 periods of the path with the paper's step
  and with the repeatable variant (home gain c), per-cycle joint change and worst margin.

and two studies beyond the paper:

* robustness (Fig. 5), the paper's stated future work: steady error and worst limit margin of both
  algorithms against measurement noise on the joints (σ_q) and white noise on ν (σ_ν), seeded;
* formula orders (Fig. 6): FLTVE's steady error against ι at fixed h for the paper's, the
  conventional and Euler's formula, with the fitted slopes (O(ι^{p+1}) for a p-th order formula);
* FLTVE vs QP-based IK (Fig. 8, :mod:`fltve_lab.experiments_qp`): the method engineers use, on the
  same experiment at the paper's three ι.

Everything measured goes to ``results.json``; ``report.md`` puts each claim of the paper next to
the measurement with a verdict (holds / partly / does not hold) and why.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import sys
import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from fltve_lab.experiments_qp import BackgroundQpRuns, QP_FIGURE, plot_qp_comparison, qp_section, qp_summary
from fltve_lab.forked import ForkedCall
from fltve_lab.formulas import get_formula
from fltve_lab.long_runs import long_run_section, long_run_study, plot_long_runs
from fltve_lab.startup_study import STARTS, lookup, startup_section, startup_study
from fltve_lab.reference import continuous_reference
from fltve_lab.robots import Robot, load_robot
from fltve_lab.simulate import RunConfig, RunResult, simulate

__all__ = [
    "PAPER_DTS",
    "Claim",
    "ReproduceResult",
    "Progress",
    "FORMULA_DTS",
    "FORMULA_NAMES",
    "JOINT_NOISE_LEVELS",
    "NU_NOISE_LEVELS",
    "fit_order",
    "formula_configs",
    "formula_key",
    "noise_key",
    "plot_formula_orders",
    "plot_robustness",
    "reproduce",
    "robustness_configs",
    "run_key",
]

Progress = Callable[[str, int, int], None]
"""progress(description, done, total): one task per description, ``done`` out of ``total``."""

PAPER_DTS: tuple[float, ...] = (0.1, 0.01, 0.001)
"""Sampling gaps ι (s) of the paper's Fig. 4; Figs. 1–3 use ι = 0.01 s."""

FIGURE_DT = 0.01
QUICK_DURATION = 8.0
SENSITIVITY_SCALE = 1.1
SENSITIVITY_DURATION = 48.0
MAX_PLOT_POINTS = 4000
ALGORITHM_LABELS = {"fltve": "FLTVE (18)", "conventional": "conventional (19)"}
COLORS = {"fltve": "tab:blue", "conventional": "tab:orange"}

REFERENCE_TOLERANCE = 1e-10
"""rtol = atol of the continuous reference (10) here: its closest margin (~6e-6 rad) moves by 3e-12 rad
against 1e-12, at three quarters of the cost."""

ROBUSTNESS_DT = 0.01
ROBUSTNESS_DURATION = 16.0
"""Long enough to include FLTVE's closest approach to the band (joint 1, lower bound, t = 12.3 s)."""
QUICK_ROBUSTNESS_DURATION = 4.0
JOINT_NOISE_LEVELS: tuple[float, ...] = (0.0, 1e-7, 1e-6, 1e-5, 1e-4)
"""σ_q, standard deviation of the measurement noise on the joints (rad)."""
NU_NOISE_LEVELS: tuple[float, ...] = (0.0, 1e-5, 1e-4, 1e-3)
"""σ_ν, standard deviation of white noise on every row of ν (m/s or rad/s)."""
ROBUSTNESS_SEED = 0
NOISE_DOMINATES = 10.0
"""A noise level counts as noise-dominated when its steady error is this many times the noise-free one."""

FORMULA_NAMES: tuple[str, ...] = ("paper", "conventional", "euler")
FORMULA_DTS: tuple[float, ...] = (0.04, 0.02, 0.01, 0.005)
FORMULA_DURATION = 16.0
"""The slowest run (ι = 0.04 s, λ = 2.5/s) stays within 10× its steady median after ~6 s; the
steady window is the last 8 s."""
PARALLEL_FIGURES = True
"""Render Figs. 1–4 in a forked process while the later runs go on (Linux, 2+ CPUs); False: serially."""
FIGURE_NAMES = {
    "fig1": "fig1_arm.png", "fig2": "fig2_joints.png", "fig3": "fig3_joint_sum.png", "fig4": "fig4_errors.png",
    "fig5": "fig5_robustness.png", "fig6": "fig6_formula_orders.png", "fig7": "fig7_long_runs.png",
    "fig8": QP_FIGURE,
}
FORMULA_COLORS = {"paper": "tab:blue", "conventional": "tab:orange", "euler": "tab:green"}

PAPER_STEADY_ERRORS = {0.1: 1e-5, 0.01: 1e-9, 0.001: 1e-13}
"""The paper's "around 1e-5, 1e-9 and 1e-13" steady tracking errors (m), Sec. V."""

ERRATA = (
    "Proof of Theorem 1 prints P₄(ς) with +17/100 ς³; from (18) it is +7/100 ς³.",
    "(1) prints the second row as θη(t) − η⁺(t) ≤ 0; it is η(t) − η⁺(t) ≤ 0. (6) prints '<'; it is '≤'.",
    "Section II names the posture vector b(t); it is d(t) of (1).",
    "θ is the lower slack in Sections III–IV and the joint vector in (19).",
    "The path repeats sin(πt/8) where two different terms were probably meant; it is run as printed.",
    "Start-up is unstated: (18)/(19) need z at t₋₁…t₋₃ and the backward difference needs three past samples.",
)


class Claim(NamedTuple):
    """One claim of the paper next to what was measured.

    Attributes:
        key: Short identifier (stable, for scripts).
        claim: What the paper says.
        source: Where it says it.
        measured: The measurement in words and numbers.
        verdict: "holds", "partly" or "does not hold".
        explanation: Why, where it does not plainly hold (empty otherwise).
        values: The numbers behind ``measured``.
    """

    key: str
    claim: str
    source: str
    measured: str
    verdict: str
    explanation: str
    values: dict


class ReproduceResult(NamedTuple):
    """What :func:`reproduce` wrote and measured.

    Attributes:
        out_dir: The output folder.
        figures: Figure name ("fig1" … "fig8") to PNG path.
        report: Path of ``report.md``.
        results: Path of ``results.json``.
        claims: The claims table.
        runs: Every simulated run, by :func:`run_key` (plus "sensitivity/…",
            "consistent_slack/…", :func:`noise_key`, :func:`formula_key` and "long/…" runs).
        diagnostics: The extra measurements (also in ``results.json``): "overshoot_at_0.1",
            "order_fit", "robustness" (Fig. 5), "formula_orders" (Fig. 6), "startup" (the start-up
            study), "long_runs" (Fig. 7, per-cycle joint change and worst margin) and "fltve_vs_qp"
            (Fig. 8).
        wall_s: Wall time of the whole reproduction, seconds.
    """

    out_dir: Path
    figures: dict[str, Path]
    report: Path
    results: Path
    claims: list[Claim]
    runs: dict[str, RunResult]
    diagnostics: dict
    wall_s: float


def run_key(algorithm: str, dt: float) -> str:
    """Key of a main run in :attr:`ReproduceResult.runs`, e.g. ``"fltve@0.01"``."""
    return f"{algorithm}@{dt:g}"


def fit_order(dts: np.ndarray, errors: np.ndarray) -> float:
    """Least-squares slope p of log10(error) = p log10(ι) + c (the paper claims p = 4)."""
    return float(np.polyfit(np.log10(np.asarray(dts, float)), np.log10(np.asarray(errors, float)), 1)[0])


# --------------------------------------------------------------------------------------- runs


def _simulate(config: RunConfig, robot: Robot, description: str, progress: Progress | None) -> RunResult:
    """simulate() with its progress forwarded under ``description``."""
    forward = None if progress is None else (lambda done, total: progress(description, done, total))
    return simulate(config, robot=robot, progress=forward)


def _run_label(algorithm: str, dt: float) -> str:
    return f"{ALGORITHM_LABELS[algorithm]}, ι = {dt:g} s"


def _main_runs(duration: float, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """The six Fig. 4 runs (Figs. 1–3 reuse the ι = 0.01 s pair)."""
    runs = {}
    for dt in PAPER_DTS:
        for algorithm in ("fltve", "conventional"):
            config = RunConfig(algorithm=algorithm, dt=dt, duration=duration)
            runs[run_key(algorithm, dt)] = _simulate(config, robot, _run_label(algorithm, dt), progress)
    return runs


def _extra_runs(quick: bool, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """Sensitivity to the path's size (the start-up check is :func:`fltve_lab.startup_study.startup_study`)."""
    duration = QUICK_DURATION if quick else SENSITIVITY_DURATION
    runs = {}
    for algorithm in ("fltve", "conventional"):
        config = RunConfig(algorithm=algorithm, dt=FIGURE_DT, duration=duration, path_scale=SENSITIVITY_SCALE)
        label = f"path ×{SENSITIVITY_SCALE:g}, {ALGORITHM_LABELS[algorithm]}"
        runs[f"sensitivity/{algorithm}"] = _simulate(config, robot, label, progress)
    return runs


def _worst(time: np.ndarray, q: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> dict:
    """Where max(q − q⁺, q⁻ − q) peaks: value (rad), time (s), joint (1-based), which bound."""
    over_upper = q - upper
    under_lower = lower - q
    violation = np.maximum(over_upper, under_lower)
    k, j = np.unravel_index(int(np.argmax(violation)), violation.shape)
    return {
        "value": float(violation[k, j]),
        "time": float(time[k]),
        "joint": int(j + 1),
        "bound": "upper" if over_upper[k, j] >= under_lower[k, j] else "lower",
    }


def _worst_violation(result: RunResult) -> dict:
    """:func:`_worst` of a run's traces."""
    return _worst(result.time, result.q, result.lower, result.upper)


def _consistent_slack_config(config: RunConfig) -> RunConfig:
    """``config`` started with slacks consistent with the band: γ(t₀)² = q⁺ − q(t₀), θ(t₀)² = q(t₀) − q⁻.

    The band is q(t₀) ± width, so both are sqrt(width) for every joint (``RunConfig.slack0``).
    """
    return config.with_(slack0=float(np.sqrt(np.deg2rad(config.width_deg))))


def _reference_states(config: RunConfig, times: np.ndarray, lam: float, robot: Robot) -> np.ndarray:
    """:func:`~fltve_lab.reference.continuous_reference` at REFERENCE_TOLERANCE."""
    return continuous_reference(config, times, lam=lam, robot=robot, rtol=REFERENCE_TOLERANCE, atol=REFERENCE_TOLERANCE)


def _overshoot_diagnostics(coarse: RunResult, robot: Robot, progress: Progress | None) -> tuple[dict, RunResult]:
    """Why FLTVE may leave the band at ι = 0.1 s: compare with (10) at the same λ, and with consistent slacks.

    Returns:
        The diagnostics, and the consistent-slack run (kept in :attr:`ReproduceResult.runs`).
    """
    config = coarse.config
    lam = config.gain / config.dt
    worst = _worst_violation(coarse)
    description = f"continuous reference (10), λ = {lam:g}/s"
    if progress is not None:
        progress(description, 0, 1)
    q_ref = _reference_states(config, coarse.time, lam, robot)[:, : coarse.q.shape[1]]
    reference = _worst(coarse.time, q_ref, coarse.lower, coarse.upper)
    k, j = int(round(worst["time"] / config.dt)), worst["joint"] - 1
    if progress is not None:
        progress(description, 1, 1)
    consistent_run = _simulate(
        _consistent_slack_config(config), robot, f"consistent slacks, FLTVE, ι = {config.dt:g} s", progress
    )
    width = np.deg2rad(config.width_deg)
    return {
        "lam": lam,
        "discrete_worst": worst,
        "reference_worst": reference,
        "reference_tolerance": REFERENCE_TOLERANCE,
        "reference_margin_at_discrete_worst": float(
            max(q_ref[k, j] - coarse.upper[k, j], coarse.lower[k, j] - q_ref[k, j])
        ),
        "discrete_minus_reference_at_worst": float(abs(coarse.q[k, j] - q_ref[k, j])),
        "slack_transient_at_worst": float((1.0 - width) * np.exp(-lam * worst["time"])),
        "consistent_slack0": consistent_run.config.slack0,
        "consistent_slack_worst": _worst_violation(consistent_run),
    }, consistent_run


def _settling(result: RunResult) -> dict:
    """Start-up error and the time after which e_k stays below 10 × the steady median."""
    errors = result.errors
    above = np.nonzero(errors > 10 * result.metrics.steady_error_median)[0]
    return {
        "max_error": float(np.max(errors)),
        "max_error_time": float(result.time[1 + int(np.argmax(errors))]),
        "settle_time": float(result.time[above[-1] + 1]) if above.size else 0.0,
    }


# ------------------------------------------------------------------ robustness, formula orders


def _sweep(configs: dict[str, RunConfig], robot: Robot, description: str, progress: Progress | None) -> dict[str, RunResult]:
    """Run ``configs`` one after another as one progress task (``done`` counts steps over all runs)."""
    total = sum(config.steps for config in configs.values())
    finished = 0
    runs = {}
    if progress is not None:
        progress(description, 0, total)
    for key, config in configs.items():
        forward = None if progress is None else (lambda done, _total, base=finished: progress(description, base + done, total))
        runs[key] = simulate(config, robot=robot, progress=forward)
        finished += config.steps
    if progress is not None:
        progress(description, total, total)
    return runs


def noise_key(algorithm: str, kind: str, level: float) -> str:
    """Key of a robustness run in :attr:`ReproduceResult.runs`, e.g. ``"noise/fltve/joint=1e-06"``.

    Args:
        algorithm: "fltve" or "conventional".
        kind: "joint" (σ_q) or "nu" (σ_ν).
        level: The standard deviation; 0 gives the shared noise-free run ``"noise/<algorithm>/none"``.
    """
    return f"noise/{algorithm}/none" if level == 0 else f"noise/{algorithm}/{kind}={level:g}"


def formula_key(formula: str, dt: float) -> str:
    """Key of a formula-order run in :attr:`ReproduceResult.runs`, e.g. ``"formula/euler@0.01"``."""
    return f"formula/{formula}@{dt:g}"


def robustness_configs(quick: bool) -> dict[str, RunConfig]:
    """The robustness runs: both algorithms, ι = 0.01 s, seed 0, each noise kind alone."""
    base = RunConfig(dt=ROBUSTNESS_DT, duration=QUICK_ROBUSTNESS_DURATION if quick else ROBUSTNESS_DURATION, seed=ROBUSTNESS_SEED)
    configs = {}
    for algorithm in ("fltve", "conventional"):
        for kind, levels, field in (("joint", JOINT_NOISE_LEVELS, "joint_noise_std"), ("nu", NU_NOISE_LEVELS, "nu_noise_std")):
            for level in levels:
                configs[noise_key(algorithm, kind, level)] = base.with_(algorithm=algorithm, **{field: level})
    return configs


def formula_configs() -> dict[str, RunConfig]:
    """The formula-order runs: FLTVE with each formula, ι in :data:`FORMULA_DTS`, h = 0.1."""
    return {
        formula_key(name, dt): RunConfig(formula=name, dt=dt, duration=FORMULA_DURATION)
        for name in FORMULA_NAMES
        for dt in FORMULA_DTS
    }


def _noise_summary(runs: dict[str, RunResult], kind: str, levels: tuple[float, ...]) -> dict:
    """Metrics against the noise level for both algorithms, with the growth per decade and the band verdict."""
    summary: dict = {"levels": list(levels)}
    for algorithm in ("fltve", "conventional"):
        metrics = [runs[noise_key(algorithm, kind, level)].metrics for level in levels]
        medians = np.array([m.steady_error_median for m in metrics])
        violations = np.array([m.max_limit_violation for m in metrics])
        sigma = np.asarray(levels, float)
        dominated = (sigma > 0) & (medians > NOISE_DOMINATES * medians[0])
        used = np.nonzero(dominated)[0]
        decades = np.diff(np.log10(sigma[used])) if used.size > 1 else np.array([])
        ratios = (medians[used[1:]] / medians[used[:-1]]) ** (1.0 / decades) if used.size > 1 else np.array([])
        outside = [float(s) for s, v in zip(sigma, violations) if v > 0]
        summary[algorithm] = {
            "steady_error_median": medians.tolist(),
            "steady_error_max": [m.steady_error_max for m in metrics],
            "max_limit_violation": violations.tolist(),
            "max_posture_drift": [m.max_posture_drift for m in metrics],
            "noise_dominated_levels": sigma[used].tolist(),
            "ratio_per_decade": ratios.tolist(),
            "slope": fit_order(sigma[used], medians[used]) if used.size > 1 else None,
            "error_per_sigma": (medians[used] / sigma[used]).tolist(),
            "leaves_band_at": outside[0] if outside else None,
        }
    return summary


def _robustness(quick: bool, robot: Robot, progress: Progress | None) -> tuple[dict[str, RunResult], dict]:
    """The robustness runs and their summary (the paper's stated future work, Sec. VI)."""
    configs = robustness_configs(quick)
    joint = {k: c for k, c in configs.items() if c.nu_noise_std == 0}
    nu = {k: c for k, c in configs.items() if k not in joint}
    runs = _sweep(joint, robot, "robustness: joint noise σ_q", progress)
    runs.update(_sweep(nu, robot, "robustness: ν noise σ_ν", progress))
    summary = {
        "dt": ROBUSTNESS_DT,
        "duration": QUICK_ROBUSTNESS_DURATION if quick else ROBUSTNESS_DURATION,
        "seed": ROBUSTNESS_SEED,
        "noise_dominates_factor": NOISE_DOMINATES,
        "joint": _noise_summary(runs, "joint", JOINT_NOISE_LEVELS),
        "nu": _noise_summary(runs, "nu", NU_NOISE_LEVELS),
    }
    return runs, summary


def _formula_orders(robot: Robot, progress: Progress | None) -> tuple[dict[str, RunResult], dict]:
    """Steady error against ι for each formula inside FLTVE, the fitted slopes and the expected ones."""
    runs = _sweep(formula_configs(), robot, "formula orders: steady error vs ι", progress)
    dts = np.array(FORMULA_DTS)
    summary: dict = {"dts": list(FORMULA_DTS), "gain": runs[formula_key(FORMULA_NAMES[0], FORMULA_DTS[0])].config.gain,
                     "duration": FORMULA_DURATION}
    for name in FORMULA_NAMES:
        formula = get_formula(name)
        results = [runs[formula_key(name, dt)] for dt in FORMULA_DTS]
        medians = np.array([r.metrics.steady_error_median for r in results])
        summary[name] = {
            "label": formula.label,
            "formula_order": formula.order,
            "expected_slope": formula.order + 1,
            "error_constant_over_b": formula.error_constant() / formula.b,
            "steady_error_median": medians.tolist(),
            "slope": fit_order(dts, medians),
            "ratio_per_halving": (medians[:-1] / medians[1:]).tolist(),
            "settle_time": [_settling(r)["settle_time"] for r in results],
            "max_limit_violation": [r.metrics.max_limit_violation for r in results],
            "failures": [r.failure for r in results if r.failure],
        }
    return runs, summary


# ------------------------------------------------------------------------------------ claims


def _decades(measured: float, claimed: float) -> float:
    return float(np.log10(measured / claimed))


def _claim_tracking(runs: dict[str, RunResult]) -> Claim:
    result = runs[run_key("fltve", FIGURE_DT)]
    s = _settling(result)
    rate = float(np.linalg.norm(result.desired[1] - result.desired[0]) / FIGURE_DT)
    holds = s["settle_time"] < 10.0 and result.metrics.steady_error_median < 1e-6
    return Claim(
        "tracking",
        "FLTVE (18) tracks the desired path online quickly (ι = 0.01 s).",
        "Sec. V, Fig. 1",
        f"largest error {s['max_error']:.2e} m at t = {s['max_error_time']:.2f} s; below 10× the steady "
        f"median ({result.metrics.steady_error_median:.1e} m) for good after t = {s['settle_time']:.2f} s.",
        "holds" if holds else "does not hold",
        f"The arm starts on the path (c = f(q(t₀))); the early error of ~ι·|l̇_d(t₀)| = {rate * FIGURE_DT:.1e} m "
        "comes from the online derivative, which has no history at t₀ and starts from l̇_d = 0.",
        {**s, "steady_error_median": result.metrics.steady_error_median},
    )


def _steady_explanation(result: RunResult) -> str:
    """Why a steady error misses the claim: still settling at the end of the run, or not."""
    errors = result.errors
    quarter = max(1, errors.size // 4)
    third, last = np.median(errors[-2 * quarter : -quarter]), np.median(errors[-quarter:])
    if last < 0.5 * third:
        return (
            f"The run ends before the error settles (median {third:.1e} m in its third quarter, {last:.1e} m in the "
            f"last): λ = h/ι = {result.config.gain / result.config.dt:g}/s makes the start-up transient slow; "
            "a longer run is needed."
        )
    return "More than a decade away from the claim although the error has settled (see Fig. 4)."


def _claim_steady(runs: dict[str, RunResult], dt: float) -> Claim:
    measured = {alg: runs[run_key(alg, dt)].metrics.steady_error_median for alg in ("fltve", "conventional")}
    claimed = PAPER_STEADY_ERRORS[dt]
    off = _decades(measured["fltve"], claimed)
    verdict = "holds" if abs(off) <= 1 else "does not hold"
    return Claim(
        f"steady_error_{dt:g}",
        f"Steady tracking error around {claimed:.0e} m at ι = {dt:g} s.",
        "Sec. V, Fig. 4",
        f"median of the last half: FLTVE {measured['fltve']:.2e} m, conventional {measured['conventional']:.2e} m "
        f"({off:+.2f} decades from the claim).",
        verdict,
        "" if verdict == "holds" else _steady_explanation(runs[run_key("fltve", dt)]),
        {"claimed": claimed, **{f"{k}_median": v for k, v in measured.items()},
         **{f"{k}_max": runs[run_key(k, dt)].metrics.steady_error_max for k in measured}},
    )


def _claim_order(runs: dict[str, RunResult]) -> Claim:
    slopes = {}
    for algorithm in ("fltve", "conventional"):
        errors = [runs[run_key(algorithm, dt)].metrics.steady_error_median for dt in PAPER_DTS]
        slopes[algorithm] = fit_order(np.array(PAPER_DTS), np.array(errors))
    verdict = "holds" if all(abs(s - 4) <= 0.5 for s in slopes.values()) else "does not hold"
    return Claim(
        "order",
        "Tracking error is O(ι⁴).",
        "Sec. V, Fig. 4; Theorem 1",
        f"least-squares slope of log10(steady median) against log10(ι) over ι = 0.1, 0.01, 0.001 s: "
        f"FLTVE {slopes['fltve']:.2f}, conventional {slopes['conventional']:.2f}.",
        verdict,
        "h = λι is held at 0.1, so λ grows as ι shrinks (1, 10, 100 /s)."
        + ("" if verdict == "holds" else " The slope is not within 4 ± 0.5: a run may not have reached steady state."),
        {f"{k}_slope": v for k, v in slopes.items()},
    )


def _claim_similar(runs: dict[str, RunResult]) -> Claim:
    ratios = {
        f"{dt:g}": runs[run_key("conventional", dt)].metrics.steady_error_median
        / runs[run_key("fltve", dt)].metrics.steady_error_median
        for dt in PAPER_DTS
    }
    holds = all(0.1 <= r <= 10 for r in ratios.values())
    return Claim(
        "similar_tracking",
        "The conventional algorithm's tracking error is similar to FLTVE's.",
        "Sec. V, Fig. 4",
        "conventional / FLTVE steady medians: " + ", ".join(f"{v:.2f} (ι = {k} s)" for k, v in ratios.items()) + ".",
        "holds" if holds else "does not hold",
        "",
        {"ratio_at_" + k: v for k, v in ratios.items()},
    )


def _claim_limits_fig2(runs: dict[str, RunResult]) -> Claim:
    worst = _worst_violation(runs[run_key("fltve", FIGURE_DT)])
    holds = worst["value"] <= 0
    return Claim(
        "fltve_limits",
        "FLTVE (18) keeps every joint inside its limits during the whole run (ι = 0.01 s).",
        "Sec. V, Fig. 2",
        f"max over steps and joints of max(q − q⁺, q⁻ − q) = {worst['value']:+.2e} rad "
        f"(joint {worst['joint']}, {worst['bound']} bound, t = {worst['time']:.2f} s).",
        "holds" if holds else "does not hold",
        f"Negative is the closest margin: joint {worst['joint']} comes within {-worst['value']:.1e} rad of its "
        "bound and no joint crosses." if holds else "A joint left its band.",
        worst,
    )


def _overshoot_explanation(d: dict) -> str:
    """Plain words for the ι = 0.1 s overshoot, from :func:`_overshoot_diagnostics` and the start-up study."""
    w, ref, cons = d["discrete_worst"], d["reference_worst"], d["consistent_slack_worst"]
    text = (
        f"At ι = 0.1 s joint {w['joint']} passes its {w['bound']} bound by {w['value']:.1e} rad at t = {w['time']:.1f} s. "
        f"With γ(t₀) = θ(t₀) = 1 the slack residuals q − q⁺ + γ², q⁻ − q + θ² start at 1 − π/12 = 0.74 and decay "
        f"as exp(−λt) with λ = h/ι = {d['lam']:g}/s, so at that time the inequality layers only guarantee the band "
        f"widened by {d['slack_transient_at_worst']:.1e} rad. The exact solution (10) at the same λ "
    )
    if ref["value"] <= 0:
        text += (
            f"stays inside (margin {d['reference_margin_at_discrete_worst']:+.1e} rad at that instant; closest "
            f"{ref['value']:+.1e} rad, joint {ref['joint']}, t = {ref['time']:.1f} s), "
        )
    else:
        text += f"leaves the band too (by {ref['value']:.1e} rad, joint {ref['joint']}, t = {ref['time']:.1f} s), "
    text += f"and the discrete run is {d['discrete_minus_reference_at_worst']:.1e} rad from it at that instant. "
    starts = d.get("starts")
    if starts is None:
        return text
    paper, consistent = starts["paper_slacks"], starts["consistent_slacks"]
    others = [s for s in paper if s != "rest"]
    listed = ", ".join(f"{name} {paper[name]:+.1e} rad" for name in others)
    if all(paper[name] <= 0 for name in others):
        text += (
            "That gap is the start-up's, not the discretisation's: the rest start repeats z(t₀) as z(t₋₁…t₋₃) "
            "although the state is already moving, and estimates l̇_d in steps 1–2 by lower-order differences. "
            f"From the Euler start or a history from the continuous solution (10) the same run stays inside: {listed}. "
        )
    else:
        text += f"Other starts give {listed}. "
    text += (
        "Started with slacks consistent with the band (γ(t₀)² = q⁺ − q(t₀), θ(t₀)² = q(t₀) − q⁻), rest gives "
        f"{cons['value']:+.1e} rad (joint {cons['joint']}, t = {cons['time']:.1f} s)"
    )
    listed = ", ".join(f"{name} {consistent[name]:+.1e} rad" for name in others)
    if cons["value"] > 0 and all(consistent[name] <= 0 for name in others):
        return text + f", again the start-up's and not an O(ι⁴) effect: from the same slacks {listed}."
    return text + f"; from the same slacks {listed}."


def _claim_limits_other(runs: dict[str, RunResult], overshoot: dict) -> Claim:
    values = {f"{dt:g}": runs[run_key("fltve", dt)].metrics.max_limit_violation for dt in PAPER_DTS}
    inside = [k for k, v in values.items() if v <= 0]
    verdict = "holds" if len(inside) == len(values) else ("partly" if inside else "does not hold")
    explanation = _overshoot_explanation(overshoot) if values["0.1"] > 0 else ""
    return Claim(
        "fltve_limits_all_dt",
        "(Implied: 'the other settings are the same' for Fig. 4.) FLTVE keeps the limits at ι = 0.1 and 0.001 s too.",
        "Sec. V, Fig. 4 runs (joints not plotted in the paper)",
        "max limit violation: " + ", ".join(f"{v:+.2e} rad (ι = {k} s)" for k, v in values.items()) + ".",
        verdict,
        explanation,
        {**{"violation_at_" + k: v for k, v in values.items()}, "overshoot": overshoot},
    )


def _claim_posture(runs: dict[str, RunResult]) -> Claim:
    drifts = {f"{dt:g}": runs[run_key("fltve", dt)].metrics.max_posture_drift for dt in PAPER_DTS}
    worst = max(drifts.values())
    return Claim(
        "fltve_posture",
        "FLTVE (18) keeps the joint sum (last link's angle) invariant.",
        "Sec. V, Fig. 3",
        f"max |Σq(t_k) − Σq(t₀)| = {worst:.1e} rad (worst over ι = 0.1, 0.01, 0.001 s).",
        "holds" if worst < 1e-8 else "does not hold",
        "",
        {"drift_at_" + k: v for k, v in drifts.items()},
    )


def _claim_conventional_posture(runs: dict[str, RunResult]) -> Claim:
    drifts = {f"{dt:g}": runs[run_key("conventional", dt)].metrics.max_posture_drift for dt in PAPER_DTS}
    least = min(drifts.values())
    return Claim(
        "conventional_posture",
        "The conventional algorithm (19) fails to keep the joint sum invariant.",
        "Sec. V, Fig. 3",
        f"max |Σq(t_k) − Σq(t₀)| = {least:.2f} rad or more (ι = 0.1, 0.01, 0.001 s).",
        "holds" if least > 1e-3 else "does not hold",
        "",
        {"drift_at_" + k: v for k, v in drifts.items()},
    )


def _sensitivity_text(fltve: RunResult, conventional: RunResult) -> str:
    """What the scaled path shows about the limits claim, in plain words."""
    head = f"On the path scaled by {SENSITIVITY_SCALE:g} ({conventional.config.duration:g} s at ι = {FIGURE_DT:g} s) "
    conv, flt = conventional.metrics.max_limit_violation, fltve.metrics.max_limit_violation
    if conv <= 0:
        return head + f"the conventional algorithm stays inside as well (closest {-conv:.1e} rad)."
    text = head + f"the conventional algorithm does leave the band (by {conv:.2e} rad); "
    if flt > 0:
        return text + (
            f"but FLTVE leaves it too (by {flt:.2e} rad, steady error max {fltve.metrics.steady_error_max:.1e} m): "
            "the printed path sits at the edge of what the ±15° band allows."
        )
    return text + f"FLTVE stays inside (closest {-flt:.1e} rad), as the paper describes."


def _claim_conventional_limits(runs: dict[str, RunResult]) -> Claim:
    values = {f"{dt:g}": runs[run_key("conventional", dt)].metrics.max_limit_violation for dt in PAPER_DTS}
    fltve_big = runs["sensitivity/fltve"]
    conv_big = runs["sensitivity/conventional"]
    left = [k for k, v in values.items() if v > 0]
    verdict = "holds" if len(left) == len(values) else ("partly" if left else "does not hold")
    sens = _sensitivity_text(fltve_big, conv_big)
    explanation = (
        "On the path as printed (with its repeated sin(πt/8)) every joint of the conventional run stays inside the "
        f"band, the closest at {-max(values.values()):.1e} rad. The claim may hold for the path the authors meant "
        "(two different terms); it cannot be checked without it. " + sens
    )
    return Claim(
        "conventional_limits",
        "The conventional algorithm (19) sometimes leaves the joint limits.",
        "Sec. V, Fig. 2",
        "max limit violation: " + ", ".join(f"{v:+.2e} rad (ι = {k} s)" for k, v in values.items()) + ".",
        verdict,
        explanation if verdict != "holds" else "",
        {
            **{"violation_at_" + k: v for k, v in values.items()},
            "scaled_path": {
                "scale": SENSITIVITY_SCALE,
                "conventional_violation": conv_big.metrics.max_limit_violation,
                "fltve_violation": fltve_big.metrics.max_limit_violation,
                "fltve_steady_error_max": fltve_big.metrics.steady_error_max,
            },
        },
    )


def build_claims(runs: dict[str, RunResult], overshoot: dict) -> list[Claim]:
    """The claims table from the runs (see :func:`reproduce`)."""
    return [
        _claim_tracking(runs),
        *(_claim_steady(runs, dt) for dt in PAPER_DTS),
        _claim_order(runs),
        _claim_similar(runs),
        _claim_limits_fig2(runs),
        _claim_limits_other(runs, overshoot),
        _claim_posture(runs),
        _claim_conventional_posture(runs),
        _claim_conventional_limits(runs),
    ]


# ----------------------------------------------------------------------------------- figures


def _stride(n: int, max_points: int = MAX_PLOT_POINTS) -> slice:
    """Every s-th sample so that at most ``max_points`` remain (for smooth signals)."""
    return slice(None, None, max(1, int(np.ceil(n / max_points))))


def _envelope(time: np.ndarray, values: np.ndarray, max_points: int = MAX_PLOT_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Bin maxima of ``values`` (at most ``max_points`` bins), so spikes survive downsampling."""
    size = max(1, int(np.ceil(values.size / max_points)))
    bins = values.size // size
    head = values[: bins * size].reshape(bins, size).max(axis=1)
    times = time[: bins * size : size]
    if bins * size < values.size:
        head = np.append(head, values[bins * size :].max())
        times = np.append(times, time[bins * size])
    return times, head


def _fixed_layout(figure: Figure, **margins: float) -> None:
    """Place the subplots by fixed margins (figure fractions) instead of a layout engine.

    Constrained layout measures every text extent on each of its passes, which was about 40 %
    of the figures' render time; these figures have a fixed structure (titles, labels, a
    legend under the grid), so margins found once keep them readable at a fraction of the cost.
    """
    figure.subplots_adjust(**margins)


def _save(figure: Figure, destination: Path) -> Path:
    figure.savefig(destination, dpi=120)
    return destination


def plot_arm(result: RunResult, robot: Robot, destination: Path, snapshots: int = 40) -> Path:
    """Fig. 1: (a) the arm at ``snapshots`` instants; (b) end-effector trajectory against l_d."""
    figure = Figure(figsize=(11, 5))
    ax_arm, ax_ee = figure.subplots(1, 2)
    _fixed_layout(figure, left=0.07, right=0.99, bottom=0.1, top=0.89, wspace=0.2)
    picks = np.linspace(0, len(result.time) - 1, snapshots).round().astype(int)
    segments = [robot.kinematics.link_points(result.q[k])[:, :2] for k in picks]
    arms = LineCollection(segments, cmap="viridis", linewidths=0.9, alpha=0.8)
    arms.set_array(result.time[picks])
    ax_arm.add_collection(arms)
    ax_arm.plot(*result.actual[_stride(len(result.time))].T, color="crimson", lw=1.2, label="end effector")
    ax_arm.plot(0, 0, "ks", ms=6, label="base")
    ax_arm.autoscale()
    figure.colorbar(arms, ax=ax_arm, label="t (s)")
    ax_arm.set(title="(a) arm trajectory, FLTVE (18)", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax_arm.legend(loc="best", fontsize=8)
    every = _stride(len(result.time))
    ax_ee.plot(*result.desired[every].T, color="black", lw=3, alpha=0.35, label=r"desired path $\mathbf{l}_d(t)$")
    ax_ee.plot(*result.actual[every].T, color=COLORS["fltve"], lw=1, label=r"actual $\mathbf{l}_a(t) = \mathbf{f}(\eta(t))$")
    ax_ee.plot(*result.actual[0], "o", color="crimson", label="start")
    ax_ee.set(title="(b) end-effector trajectory", xlabel="x (m)", ylabel="y (m)", aspect="equal")
    ax_ee.legend(loc="best", fontsize=8)
    figure.suptitle(f"Fig. 1: six-link arm, ι = {result.config.dt:g} s, h = {result.config.gain:g}, paper's path")
    return _save(figure, destination)


def plot_joints(fltve: RunResult, conventional: RunResult, destination: Path) -> Path:
    """Fig. 2: joint angles η_i(t) of both algorithms against the band η(t₀) ± π/12."""
    n = fltve.q.shape[1]
    columns = 3
    rows = int(np.ceil(n / columns))
    figure = Figure(figsize=(12, 3.2 * rows))
    axes = np.atleast_1d(figure.subplots(rows, columns, sharex=True)).ravel()
    inch = 1 / (3.2 * rows)  # one inch as a fraction of the height
    _fixed_layout(figure, left=0.055, right=0.99, bottom=0.85 * inch, top=1 - 0.62 * inch, wspace=0.24, hspace=0.5 * inch * rows)
    every = _stride(len(fltve.time))
    for i, ax in enumerate(axes[:n]):
        for result, algorithm in ((fltve, "fltve"), (conventional, "conventional")):
            ax.plot(result.time[every], result.q[every, i], color=COLORS[algorithm], lw=1, label=ALGORITHM_LABELS[algorithm])
        ax.plot(fltve.time[every], fltve.upper[every, i], "k--", lw=0.9, label=r"limits $\eta^\pm$")
        ax.plot(fltve.time[every], fltve.lower[every, i], "k--", lw=0.9)
        ax.set(title=f"joint {i + 1}", ylabel=rf"$\eta_{{{i + 1}}}$ (rad)")
    for ax in axes[n:]:
        ax.set_visible(False)
    for ax in axes[max(0, n - columns) : n]:
        ax.set_xlabel("t (s)")
    figure.suptitle(f"Fig. 2: joint angles and limits η(t₀) ± π/12, ι = {fltve.config.dt:g} s")
    figure.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncols=3)
    return _save(figure, destination)


def plot_joint_sum(fltve: RunResult, conventional: RunResult, destination: Path) -> Path:
    """Fig. 3: (a) Σ η_i(t) of both algorithms; (b) its drift |Σ η(t) − Σ η(t₀)|, log scale."""
    figure = Figure(figsize=(11, 4.2))
    ax_sum, ax_drift = figure.subplots(1, 2)
    _fixed_layout(figure, left=0.07, right=0.99, bottom=0.12, top=0.87, wspace=0.22)
    for result, algorithm in ((fltve, "fltve"), (conventional, "conventional")):
        every = _stride(len(result.time))
        total = result.q.sum(axis=1)
        ax_sum.plot(result.time[every], total[every], color=COLORS[algorithm], label=ALGORITHM_LABELS[algorithm])
        times, drift = _envelope(result.time, np.maximum(np.abs(total - total[0]), 1e-17))
        ax_drift.semilogy(times, drift, color=COLORS[algorithm], lw=1, label=ALGORITHM_LABELS[algorithm])
    ax_sum.set(title="(a) sum of joint angles", xlabel="t (s)", ylabel=r"$\sum_i \eta_i$ (rad)")
    ax_drift.set(title="(b) drift (exact zeros drawn at 1e-17)", xlabel="t (s)", ylabel=r"$|\sum_i \eta_i(t) - \sum_i \eta_i(t_0)|$ (rad)")
    ax_sum.legend(loc="best", fontsize=8)
    ax_drift.legend(loc="best", fontsize=8)
    figure.suptitle(f"Fig. 3: posture of the last link, ι = {fltve.config.dt:g} s")
    return _save(figure, destination)


def plot_errors(runs: dict[str, RunResult], destination: Path) -> Path:
    """Fig. 4: tracking error e(t_{k+1}) = ‖l_a − l_d‖ for ι = 0.1, 0.01, 0.001 s, both, log scale."""
    figure = Figure(figsize=(11, 8.5))
    axes = figure.subplots(len(PAPER_DTS), 1, sharex=True)
    _fixed_layout(figure, left=0.07, right=0.99, bottom=0.06, top=0.915, hspace=0.19)
    for ax, dt, letter in zip(axes, PAPER_DTS, "abc"):
        for algorithm in ("fltve", "conventional"):
            result = runs[run_key(algorithm, dt)]
            times, errors = _envelope(result.time[1:], result.errors)
            ax.semilogy(times, errors, color=COLORS[algorithm], lw=0.9, label=ALGORITHM_LABELS[algorithm])
        ax.axhline(PAPER_STEADY_ERRORS[dt], color="gray", ls=":", lw=1.2, label=f"paper: around {PAPER_STEADY_ERRORS[dt]:.0e} m")
        ax.set(title=f"({letter}) ι = {dt:g} s (λ = {runs[run_key('fltve', dt)].config.gain / dt:g}/s)", ylabel=r"$e(t_{k+1})$ (m)")
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    figure.suptitle(r"Fig. 4: tracking error $e(t_{k+1}) = \|\mathbf{l}_a(t_{k+1}) - \mathbf{l}_d(t_{k+1})\|$, h = 0.1 (bin maxima shown)")
    return _save(figure, destination)


def _zero_position(levels: np.ndarray) -> float:
    """Where σ = 0 is drawn on a log axis: one decade below the smallest positive level."""
    return float(levels[levels > 0].min() / 10)


def _noise_axis(ax, levels: np.ndarray, symbol: str, unit: str) -> None:
    """Log x axis with σ = 0 drawn one decade left of the rest and labelled "0"."""
    zero = _zero_position(levels)
    ax.set_xscale("log")
    ticks = [zero, *levels[levels > 0]]
    ax.set_xticks(ticks, ["0", *[f"$10^{{{int(round(np.log10(v)))}}}$" for v in levels[levels > 0]]])
    ax.minorticks_off()
    ax.axvspan(zero * 10**-0.3, zero * 10**0.5, color="0.93", zorder=0)
    ax.set_xlim(zero * 10**-0.3, levels.max() * 10**0.3)
    ax.set_xlabel(f"noise level {symbol} ({unit}); '0' = noise-free" if unit else f"noise level {symbol}; '0' = noise-free")


def plot_robustness(summary: dict, destination: Path) -> Path:
    """Fig. 5: steady error median and worst limit margin against the noise level, both algorithms.

    Rows: measurement noise on the joints (σ_q, rad) and white noise on ν (σ_ν). Left: steady
    error median (log-log) with a slope-1 guide (error ∝ σ). Right: max over the run of
    max(q − q⁺, q⁻ − q) on a symmetric-log scale; above 0 a joint left its band.
    """
    figure = Figure(figsize=(12, 8.4))
    axes = figure.subplots(2, 2)
    _fixed_layout(figure, left=0.065, right=0.99, bottom=0.115, top=0.925, wspace=0.22, hspace=0.27)
    rows = (("joint", r"$\sigma_q$", "rad", "measurement noise on the joints"), ("nu", r"$\sigma_\nu$", "m/s, rad/s", "white noise on ν"))
    for (ax_error, ax_margin), (kind, symbol, unit, title), letter in zip(axes, rows, ("ab", "cd")):
        data = summary[kind]
        levels = np.array(data["levels"], float)
        positive = levels > 0
        zero = _zero_position(levels)
        for algorithm in ("fltve", "conventional"):
            item = data[algorithm]
            color, label = COLORS[algorithm], ALGORITHM_LABELS[algorithm]
            style = dict(marker="o", ls="-", ms=8) if algorithm == "fltve" else dict(marker="s", ls="--", ms=5, mfc="white")
            for ax, values in ((ax_error, np.array(item["steady_error_median"])), (ax_margin, np.array(item["max_limit_violation"]))):
                ax.plot(levels[positive], values[positive], color=color, label=label, **style)
                # σ = 0 sits apart on the log axis, not joined to the rest.
                ax.plot(np.full((~positive).sum(), zero), values[~positive], color=color, **{**style, "ls": "none"})
        ax_error.set_yscale("log")
        fltve = data["fltve"]
        if fltve["noise_dominated_levels"]:
            anchor_s = fltve["noise_dominated_levels"][0]
            anchor_e = fltve["steady_error_median"][data["levels"].index(anchor_s)]
            guide = levels[levels >= anchor_s]
            ax_error.loglog(guide, anchor_e * guide / anchor_s / 3, "k:", lw=1.2, label=r"guide: slope 1 ($e \propto \sigma$), shifted down")
        ax_error.set(title=f"({letter[0]}) steady error, {title}", ylabel=r"steady median of $e_k$ (m)")
        _noise_axis(ax_error, levels, symbol, unit)
        ax_margin.set_yscale("symlog", linthresh=1e-6)
        ax_margin.axhline(0.0, color="crimson", lw=1.0, ls="--", label="band edge (above: outside)")
        ax_margin.axhspan(0.0, 1.0, color="crimson", alpha=0.06, zorder=0)
        low = min(min(data[a]["max_limit_violation"]) for a in ("fltve", "conventional"))
        high = max(max(data[a]["max_limit_violation"]) for a in ("fltve", "conventional"))
        ax_margin.set_ylim(low * 3, max(high, 1e-6) * 30)
        ax_margin.set(
            title=f"({letter[1]}) worst limit margin, {title}",
            ylabel=r"$\max_{k,i}\,\max(q - q^+,\ q^- - q)$ (rad)",
        )
        _noise_axis(ax_margin, levels, symbol, unit)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    edge_handles, edge_labels = axes[0, 1].get_legend_handles_labels()
    figure.legend(handles + edge_handles[-1:], labels + edge_labels[-1:], loc="lower center", ncols=4)
    figure.suptitle(
        f"Fig. 5: robustness, ι = {summary['dt']:g} s, h = 0.1, {summary['duration']:g} s runs, seed {summary['seed']} "
        "(steady = last half)"
    )
    return _save(figure, destination)


def plot_formula_orders(summary: dict, destination: Path) -> Path:
    """Fig. 6: FLTVE's steady error against ι for each formula (h fixed), with ι^{p+1} guides."""
    figure = Figure(figsize=(8.5, 6))
    ax = figure.subplots()
    _fixed_layout(figure, left=0.095, right=0.99, bottom=0.085, top=0.88)
    dts = np.array(summary["dts"], float)
    guides_drawn = set()
    for name in FORMULA_NAMES:
        item = summary[name]
        errors = np.array(item["steady_error_median"])
        style = {"paper": dict(marker="o", ls="-", ms=8), "conventional": dict(marker="s", ls="--", ms=5, mfc="white")}.get(
            name, dict(marker="^", ls="-", ms=7)
        )
        ax.loglog(dts, errors, color=FORMULA_COLORS[name], lw=1.5, **style,
                  label=f"{item['label']} (order p = {item['formula_order']}): fitted slope {item['slope']:.2f}")
        order = item["expected_slope"]
        if order not in guides_drawn:
            guides_drawn.add(order)
            ax.loglog(dts, errors[-1] * (dts / dts[-1]) ** order * 0.4, color="0.4", ls=(0, (2, 2)), lw=1,
                      label=rf"guide $\propto \iota^{{{order}}}$ = $\iota^{{p+1}}$ (shifted down)")
    ax.set(
        xlabel=r"sampling gap $\iota$ (s)",
        ylabel=r"steady median of $e_k$ (m)",
        title=rf"h = λι = {summary['gain']:g} fixed (λ = {summary['gain'] / dts.max():g} … {summary['gain'] / dts.min():g}/s), "
        f"{summary['duration']:g} s runs, steady = last half",
    )
    ax.set_xticks(dts, [f"{d:g}" for d in dts])
    ax.minorticks_off()
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(True, which="major", alpha=0.3)
    figure.suptitle("Fig. 6: FLTVE (18) with each discretisation formula: steady error against ι")
    return _save(figure, destination)


FigureJob = Callable[[Path], Path]


def _paper_figure_jobs(runs: dict[str, RunResult], robot: Robot) -> dict[str, FigureJob]:
    """Figs. 1–4 (they need only the paper's runs)."""
    fltve = runs[run_key("fltve", FIGURE_DT)]
    conventional = runs[run_key("conventional", FIGURE_DT)]
    return {
        "fig1": lambda path: plot_arm(fltve, robot, path),
        "fig2": lambda path: plot_joints(fltve, conventional, path),
        "fig3": lambda path: plot_joint_sum(fltve, conventional, path),
        "fig4": lambda path: plot_errors(runs, path),
    }


def _render(jobs: dict[str, FigureJob], out_dir: Path, on_done: Callable[[], None] | None = None) -> dict[str, Path]:
    figures = {}
    for key, job in jobs.items():
        figures[key] = job(out_dir / FIGURE_NAMES[key])
        if on_done is not None:
            on_done()
    return figures


def _can_fork() -> bool:
    """Whether figures may render in a forked process: Linux, fork available, more than one CPU."""
    return (
        PARALLEL_FIGURES
        and sys.platform.startswith("linux")
        and "fork" in multiprocessing.get_all_start_methods()
        and (os.cpu_count() or 1) > 1
    )


class _BackgroundFigures:
    """Figures rendered in a forked child process (:class:`fltve_lab.forked.ForkedCall`) while
    this one goes on simulating; where fork is unavailable (or the child fails) they are
    rendered here, in :meth:`result`.
    """

    def __init__(self, jobs: dict[str, FigureJob], out_dir: Path):
        self.jobs = jobs
        self.out_dir = out_dir
        self._call = ForkedCall(lambda: _render(jobs, out_dir), parallel=_can_fork())

    @property
    def process(self):
        """The child process, or None."""
        return self._call.process

    def result(self, on_done: Callable[[], None] | None = None) -> dict[str, Path]:
        """Wait for the child and return its figures (rendering them here if it could not)."""
        ok, figures = self._call.forked_result()
        if not ok:
            return _render(self.jobs, self.out_dir, on_done)
        for _ in figures:
            if on_done is not None:
                on_done()
        return figures

    def close(self) -> None:
        """Join the child (terminating it if this process is leaving early)."""
        self._call.close()


# ------------------------------------------------------------------------- report and json


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _claims_table(claims: list[Claim]) -> list[str]:
    lines = ["| # | Claim of the paper | Where | Measured | Verdict |", "|---|---|---|---|---|"]
    for i, c in enumerate(claims, 1):
        note = f" [{i}]" if c.explanation else ""
        lines.append(f"| {i} | {_cell(c.claim)} | {_cell(c.source)} | {_cell(c.measured)} | **{c.verdict}**{note} |")
    lines.append("")
    lines += [f"[{i}] {c.explanation}\n" for i, c in enumerate(claims, 1) if c.explanation]
    return lines


def _runs_table(runs: dict[str, RunResult]) -> list[str]:
    lines = [
        "| run | ι (s) | λ (1/s) | T (s) | steps | steady median (m) | steady max (m) | max limit violation (rad) | max posture drift (rad) | µs/step |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for key, r in runs.items():
        m = r.metrics
        lines.append(
            f"| {key} | {r.config.dt:g} | {r.config.gain / r.config.dt:g} | {r.config.duration:g} | {m.steps} | "
            f"{m.steady_error_median:.2e} | {m.steady_error_max:.2e} | {m.max_limit_violation:+.2e} | "
            f"{m.max_posture_drift:.2e} | {r.step_us:.0f} |"
        )
    return lines


def _levels_text(levels: list[float]) -> str:
    return ", ".join(f"{v:g}" for v in levels)


def _noise_reading(data: dict, symbol: str, unit: str, kind: str) -> list[str]:
    """Plain-words reading of one noise sweep (from :func:`_noise_summary`).

    Args:
        data: The sweep's summary.
        symbol: σ_q or σ_ν.
        unit: Unit of the noise level, as written after a number ("rad", "m/s or rad/s").
        kind: "joint" or "nu".
    """
    lines = []
    gain_unit = "m/rad" if kind == "joint" else "s"
    levels = data["levels"]
    for algorithm in ("fltve", "conventional"):
        item = data[algorithm]
        label = ALGORITHM_LABELS[algorithm]
        if item["ratio_per_decade"]:
            ratios = item["ratio_per_decade"]
            lines.append(
                f"- {label}: noise dominates the error from {symbol} = {item['noise_dominated_levels'][0]:g} {unit} on "
                f"(more than {NOISE_DOMINATES:g}× the noise-free {item['steady_error_median'][0]:.1e} m); there the steady "
                f"median grows ×{min(ratios):.2f}–{max(ratios):.2f} per decade (fitted slope {item['slope']:.3f}): in "
                f"proportion to {symbol}, e ≈ {np.mean(item['error_per_sigma']):.3g} {gain_unit} × {symbol}."
            )
        else:
            lines.append(f"- {label}: no level is noise-dominated; the error stays at the noise-free {item['steady_error_median'][0]:.1e} m.")
    fltve, conventional = data["fltve"], data["conventional"]
    violations = fltve["max_limit_violation"]
    if fltve["leaves_band_at"] is None:
        lines.append(
            f"- FLTVE keeps every joint inside the band at every level: worst margin {violations[0]:+.2e} rad noise-free, "
            f"{max(violations):+.2e} rad at worst."
        )
    else:
        first = fltve["leaves_band_at"]
        inside = [s for s, v in zip(levels, violations) if v <= 0 and s < first]
        lines.append(
            f"- FLTVE keeps the band up to {symbol} = {max(inside) if inside else 0:g} {unit} (worst margin there "
            f"{violations[levels.index(max(inside) if inside else 0)]:+.2e} rad; noise-free {violations[0]:+.2e} rad) and leaves it "
            f"at {symbol} = {first:g} {unit}, by {violations[levels.index(first)]:.1e} rad, once the noise-driven motion of "
            f"the joints is no longer small against the noise-free run's closest approach ({-violations[0]:.2e} rad)."
        )
    conv = np.array(conventional["max_limit_violation"])
    lines.append(
        f"- The conventional algorithm ignores the limits: its worst margin is {conv[0]:+.2e} rad noise-free and moves by "
        f"at most {np.max(np.abs(conv - conv[0])):.1e} rad with noise"
        + (f"; it is outside the band at {symbol} = {conventional['leaves_band_at']:g} {unit}." if conventional["leaves_band_at"] is not None else
           "; whether it leaves the band is decided by the path, not by the noise.")
    )
    drift = np.array(fltve["max_posture_drift"])
    if kind == "nu":
        lines.append(
            f"- ν noise enters the posture row A q̇ = d of (9) directly, so FLTVE's joint sum drifts: max |Σq − Σq(t₀)| = "
            + ", ".join(f"{d:.1e} rad ({symbol} = {s:g})" for s, d in zip(levels[1:], drift[1:]))
            + f" (noise-free {drift[0]:.1e} rad)."
        )
    else:
        lines.append(
            f"- Measurement noise does not disturb FLTVE's joint sum (max drift {np.max(drift):.1e} rad at every level): "
            "the posture row A q̇ = 0 does not read q."
        )
    return lines


def _noise_table(data: dict, symbol: str, unit: str) -> list[str]:
    lines = [
        f"| {symbol} ({unit}) | FLTVE steady median (m) | FLTVE worst margin (rad) | FLTVE posture drift (rad) "
        "| conventional steady median (m) | conventional worst margin (rad) |",
        "|---|---|---|---|---|---|",
    ]
    f, c = data["fltve"], data["conventional"]
    for i, level in enumerate(data["levels"]):
        lines.append(
            f"| {level:g} | {f['steady_error_median'][i]:.3e} | {f['max_limit_violation'][i]:+.3e} | {f['max_posture_drift'][i]:.1e} "
            f"| {c['steady_error_median'][i]:.3e} | {c['max_limit_violation'][i]:+.3e} |"
        )
    return lines


def _robustness_section(summary: dict, *, quick: bool) -> list[str]:
    lines = [
        "## Robustness to noise (the paper's stated future work)",
        "",
        f"Both algorithms at ι = {summary['dt']:g} s, h = 0.1, on the paper's path and band, {summary['duration']:g} s runs, "
        f"seed {summary['seed']} (so every number repeats). Measurement noise: the controller evaluates f, J and the limit "
        "rows at q̂_k = q_k + n_k, n_k ~ N(0, σ_q² I), while its multistep history keeps the commanded joints. ν noise: "
        "white noise N(0, σ_ν²) on every row of ν (m/s in the tracking rows, rad/s in the others), so ν̃ gains ι w_k. "
        "Errors are of the true joints; the worst margin is max over the run of max(q − q⁺, q⁻ − q) (> 0: outside). "
        "Each kind of noise is applied alone; '0' is the shared noise-free run. Fig. 5 draws both.",
        "",
    ]
    if quick:
        lines += [
            f"> Quick mode: {summary['duration']:g} s runs end before FLTVE's closest approach to the band (joint 1, "
            "t ≈ 12.3 s), so the margins here are not the full run's; the error's growth with σ is.",
            "",
        ]
    lines += ["Measurement noise on the joints:", "", *_noise_table(summary["joint"], "σ_q", "rad"), ""]
    lines += _noise_reading(summary["joint"], "σ_q", "rad", "joint") + [""]
    lines += ["White noise on ν:", "", *_noise_table(summary["nu"], "σ_ν", "m/s, rad/s"), ""]
    lines += _noise_reading(summary["nu"], "σ_ν", "m/s or rad/s", "nu") + [""]
    return lines


def _formula_section(summary: dict) -> list[str]:
    dts = summary["dts"]
    lines = [
        "## Discretisation formula orders (FLTVE with each formula)",
        "",
        f"FLTVE (18) on the paper's experiment with its multistep formula replaced (`RunConfig(formula=...)`), "
        f"h = {summary['gain']:g} fixed, ι = {_levels_text(dts)} s (λ = h/ι = "
        f"{_levels_text([summary['gain'] / d for d in dts])}/s), {summary['duration']:g} s runs, steady = last half. Fig. 6 draws them.",
        "",
        "| formula | order p | expected slope p + 1 | " + " | ".join(f"ι = {d:g} s (m)" for d in dts)
        + " | fitted slope | ratio per halving of ι | slowest settle (s) | worst margin (rad) |",
        "|---|---|---|" + "---|" * len(dts) + "---|---|---|---|",
    ]
    for name in FORMULA_NAMES:
        item = summary[name]
        lines.append(
            f"| {name} | {item['formula_order']} | {item['expected_slope']} | "
            + " | ".join(f"{e:.2e}" for e in item["steady_error_median"])
            + f" | **{item['slope']:.2f}** | {', '.join(f'{r:.1f}' for r in item['ratio_per_halving'])} "
            f"| {max(item['settle_time']):.1f} | {max(item['max_limit_violation']):+.1e} |"
        )
    paper, conventional = summary["paper"], summary["conventional"]
    measured_ratio = np.array(paper["steady_error_median"]) / np.array(conventional["steady_error_median"])
    lines += [
        "",
        "Why p + 1: with the formula's local truncation error τ_k = C ι^{p+1} z^{(p+1)} + …, the tracking error obeys "
        "e_{k+1} ≈ Σ a_i e_{k−i} − b h e_k + τ_k, whose steady state (Σ a_i = 1) is e ≈ τ/(b h). With h held fixed this is "
        "O(ι^{p+1}): O(ι⁴) for the paper's and the conventional formula (both third order), O(ι²) for Euler. (At fixed λ "
        "instead, h = λι shrinks with ι and the order would be p.) The online backward difference for l̇_d (third order) "
        "adds an O(ι⁴) term common to all three formulas, which Euler's O(ι²) swamps.",
        "",
        f"Measured: the fitted slopes are {paper['slope']:.2f} (paper), {conventional['slope']:.2f} (conventional), "
        f"{summary['euler']['slope']:.2f} (Euler) against 4, 4, 2. The leading constants C_{{p+1}}/b are "
        f"{paper['error_constant_over_b']:.3f} (paper) and {conventional['error_constant_over_b']:.3f} (conventional), a "
        f"ratio of {paper['error_constant_over_b'] / conventional['error_constant_over_b']:.3f}; the measured paper/conventional "
        f"error ratio is {measured_ratio.min():.3f}–{measured_ratio.max():.3f}: close to 1, so the leading constants alone do "
        "not set it (the common derivative term and the path's higher derivatives enter as well).",
        "",
    ]
    slowest = max(max(summary[name]["settle_time"]) for name in FORMULA_NAMES)
    window = summary["duration"] / 2
    lines[-2] += (
        f" The slowest run stays below 10× its steady median after t = {slowest:.1f} s, "
        + (f"before the steady window starts at {window:g} s." if slowest < window else
           f"after the steady window starts at {window:g} s: the slopes above are not yet steady-state ones.")
    )
    for name in FORMULA_NAMES:
        outside = [f"{d:g}" for d, v in zip(dts, summary[name]["max_limit_violation"]) if v > 0]
        if outside:
            lines += [
                f"With the {name} formula FLTVE leaves the band at ι = {', '.join(outside)} s (worst "
                f"{max(summary[name]['max_limit_violation']):+.1e} rad), where its steady tracking error is "
                f"{max(summary[name]['steady_error_median']):.1e} m; the inequality layers are discretised by the same "
                "formula, so a low-order formula blurs the band as it blurs the path.",
                "",
            ]
    return lines


def write_report(
    destination: Path,
    claims: list[Claim],
    runs: dict[str, RunResult],
    figures: dict[str, Path],
    diagnostics: dict,
    *,
    quick: bool,
    wall_s: float,
) -> Path:
    """Write ``report.md``: claims, figures, robustness, formula orders, all runs, start-up, errata.

    Args:
        destination: Path of the report.
        claims: The claims table.
        runs: Every run, by key.
        figures: Figure key to PNG path (linked from the report).
        diagnostics: :attr:`ReproduceResult.diagnostics` (its "robustness" and "formula_orders").
        quick: Whether the runs were shortened.
        wall_s: Wall time, seconds.
    """
    lines = ["# Reproduction of Section V: claims against measurements", ""]
    if quick:
        lines += [
            f"> **Quick mode**: every run is shortened to {QUICK_DURATION:g} s. These are not the paper's 80 s runs; "
            "at ι = 0.1 s (λ = 1/s) the start-up transient has not died out, so steady errors and the fitted "
            "order are not the paper's quantities. Run without `--quick` for the real comparison.",
            "",
        ]
    lines += [
        "Settings (the paper's Section V): six-link planar arm, 1 m links; η(t₀) = [3π/4, −π/2, −π/4, π/6, π/3, −π/6] rad; "
        "γ(t₀) = θ(t₀) = 1; constant limits η(t₀) ± π/12; h = 0.1; posture task A = [1 … 1], B = 0, d = 0; "
        "the path exactly as printed with c = f(η(t₀)); l̇_d by the paper's backward difference; "
        "ι = 0.1, 0.01, 0.001 s. Errors e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖; steady = the last half of the run. "
        "(η in the paper is q in the code.)",
        "",
        "## Claims",
        "",
        *_claims_table(claims),
        "## Figures",
        "",
        *[f"![{key}]({path.name})\n" for key, path in figures.items()],
        *_robustness_section(diagnostics["robustness"], quick=quick),
        *_formula_section(diagnostics["formula_orders"]),
        *long_run_section(diagnostics["long_runs"], figures["fig7"].name),
        *qp_section(diagnostics["fltve_vs_qp"]),
        "## All runs",
        "",
        *_runs_table(runs),
        "",
        *startup_section(diagnostics["startup"]),
        "## Errata in the printed text",
        "",
        *[f"- {item}" for item in ERRATA],
        "",
        f"Generated by `fltve-lab reproduce{' --quick' if quick else ''}` in {wall_s:.1f} s.",
        "",
    ]
    destination.write_text("\n".join(lines), encoding="utf-8")
    return destination


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def write_results(
    destination: Path, claims: list[Claim], runs: dict[str, RunResult], diagnostics: dict, *, quick: bool, wall_s: float
) -> Path:
    """Write ``results.json``: every run's settings and metrics, the diagnostics, the claims."""
    data = {
        "quick": quick,
        "wall_s": wall_s,
        "paper_steady_errors": {f"{k:g}": v for k, v in PAPER_STEADY_ERRORS.items()},
        "runs": {key: {**r.summary(), "worst_violation": _worst_violation(r), **_settling(r)} for key, r in runs.items()},
        "diagnostics": diagnostics,
        "claims": [c._asdict() for c in claims],
        "startup": "rest: z(t₋₁..t₋₃) = z(t₀); l̇_d = 0 at k = 0, then 1st/2nd-order backward differences",
        "errata": list(ERRATA),
    }
    destination.write_text(json.dumps(_jsonable(data), indent=2, ensure_ascii=False), encoding="utf-8")
    return destination


# --------------------------------------------------------------------------------- reproduce


def reproduce(out_dir: str | Path, *, progress: Progress | None = None, quick: bool = False) -> ReproduceResult:
    """Rerun the paper's Section V and write Figs. 1–8, ``report.md`` and ``results.json``.

    Beyond the paper's Figs. 1–4 it measures robustness to noise (Fig. 5, the paper's stated future
    work), the order of each discretisation formula inside FLTVE (Fig. 6), the start-up's effect
    at ι = 0.1 and 0.01 s, 20-period long runs with and without the home gain (Fig. 7), and
    FLTVE against QP-based IK (Fig. 8).

    Args:
        out_dir: Output folder (created if missing).
        progress: Called as progress(description, done, total) while it runs; each description
            names one task ("FLTVE (18), ι = 0.01 s", "robustness: joint noise σ_q", "figures", ...)
            whose ``done`` grows to ``total``.
        quick: Shorten the paper's runs to 8 s and the robustness runs to 4 s (for tests and smoke
            checks; not the paper's experiment). The formula-order runs are the same in both modes.

    Returns:
        Paths written, the claims table, every run and the diagnostics.
    """
    started = _time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = load_robot("planar6")
    duration = QUICK_DURATION if quick else 80.0
    background_qp = BackgroundQpRuns(PAPER_DTS, duration, robot, parallel=_can_fork())
    try:
        runs = _main_runs(duration, robot, progress)
    except BaseException:
        background_qp.close()
        raise
    total_figures = len(FIGURE_NAMES)
    finished = []

    def figure_done() -> None:
        finished.append(None)
        if progress is not None:
            progress("figures", len(finished), total_figures)

    if progress is not None:
        progress("figures", 0, total_figures)
    background = _BackgroundFigures(_paper_figure_jobs(dict(runs), robot), out_dir)
    try:
        runs.update(_extra_runs(quick, robot, progress))
        overshoot, consistent = _overshoot_diagnostics(runs[run_key("fltve", 0.1)], robot, progress)
        runs["consistent_slack/fltve@0.1"] = consistent
        startup = startup_study(robot, QUICK_DURATION if quick else 80.0, progress)
        overshoot["starts"] = {
            "paper_slacks": {start: lookup(startup, 0.1, start)["max_limit_violation"] for start in STARTS},
            "consistent_slacks": {start: lookup(startup, 0.1, start, True)["max_limit_violation"] for start in STARTS},
        }
        noise_runs, robustness = _robustness(quick, robot, progress)
        formula_runs, orders = _formula_orders(robot, progress)
        long_runs, long_summary = long_run_study(robot, progress)
        runs.update(noise_runs)
        runs.update(formula_runs)
        runs.update(long_runs)
        runs.update(background_qp.result(progress))
        versus_qp = qp_summary(runs, PAPER_DTS)
        claims = build_claims(runs, overshoot)
        studies = {
            "fig5": lambda path: plot_robustness(robustness, path),
            "fig6": lambda path: plot_formula_orders(orders, path),
            "fig7": lambda path: plot_long_runs(long_summary, path),
            "fig8": lambda path: plot_qp_comparison(runs, versus_qp, path),
        }
        figures = _render(studies, out_dir, figure_done)
        figures = {**background.result(figure_done), **figures}
    finally:
        background.close()
        background_qp.close()
    figures = {key: figures[key] for key in FIGURE_NAMES}
    by_key = {c.key: c for c in claims}
    diagnostics = {
        "overshoot_at_0.1": overshoot,
        "order_fit": by_key["order"].values,
        "robustness": robustness,
        "formula_orders": orders,
        "startup": startup,
        "long_runs": long_summary,
        "fltve_vs_qp": versus_qp,
    }
    wall_s = _time.perf_counter() - started
    results = write_results(out_dir / "results.json", claims, runs, diagnostics, quick=quick, wall_s=wall_s)
    report = write_report(out_dir / "report.md", claims, runs, figures, diagnostics, quick=quick, wall_s=wall_s)
    return ReproduceResult(out_dir, figures, report, results, claims, runs, diagnostics, wall_s)
