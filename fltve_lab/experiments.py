"""The paper's Section V experiment, rerun headless: Figs. 1–4, a claims table, results.json.

:func:`reproduce` runs FLTVE (18) and the conventional algorithm (19) on the six-link planar arm
with the paper's settings (q(t₀) as printed, γ(t₀) = θ(t₀) = 1, band q(t₀) ± π/12, h = 0.1, the
path as printed, 80 s) at ι = 0.1, 0.01 and 0.001 s, all through
:func:`fltve_lab.simulate.simulate`. It adds three cheap diagnostics that the claims depend on:

* sensitivity: both algorithms on the paper's path scaled by 1.1 (one period, 48 s at ι = 0.01 s),
  because on the path as printed the conventional algorithm never leaves the band;
* the ι = 0.1 s overshoot: the continuous solution (10) at the same λ = h/ι = 1/s
  (:mod:`fltve_lab.reference`), and FLTVE (18) started with slacks consistent with the band;
* start-up: FLTVE at ι = 0.01 s with the "euler" start-up instead of "rest".

Everything measured goes to ``results.json``; ``report.md`` puts each claim of the paper next to
the measurement with a verdict (holds / partly / does not hold) and why.
"""

from __future__ import annotations

import json
import time as _time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from fltve_lab.controllers import FltveController
from fltve_lab.reference import continuous_reference
from fltve_lab.robots import Robot, load_robot
from fltve_lab.simulate import RunConfig, RunResult, build_controller, build_path, simulate

__all__ = [
    "PAPER_DTS",
    "Claim",
    "ReproduceResult",
    "Progress",
    "fit_order",
    "reproduce",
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
        figures: Figure name ("fig1" … "fig4") to PNG path.
        report: Path of ``report.md``.
        results: Path of ``results.json``.
        claims: The claims table.
        runs: Every simulated run, by :func:`run_key` (plus "sensitivity/…" and "startup/…").
        diagnostics: The extra measurements the claims use (also in ``results.json``).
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
    """Sensitivity to the path's size, and the start-up check."""
    duration = QUICK_DURATION if quick else SENSITIVITY_DURATION
    runs = {}
    for algorithm in ("fltve", "conventional"):
        config = RunConfig(algorithm=algorithm, dt=FIGURE_DT, duration=duration, path_scale=SENSITIVITY_SCALE)
        label = f"path ×{SENSITIVITY_SCALE:g}, {ALGORITHM_LABELS[algorithm]}"
        runs[f"sensitivity/{algorithm}"] = _simulate(config, robot, label, progress)
    config = RunConfig(dt=FIGURE_DT, duration=QUICK_DURATION if quick else 80.0, startup="euler")
    runs["startup/euler"] = _simulate(config, robot, "start-up 'euler', FLTVE (18)", progress)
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


def _consistent_slack_run(config: RunConfig, robot: Robot) -> dict:
    """Worst violation of FLTVE (18) started with γ(t₀)² = q⁺ − q(t₀), θ(t₀)² = q(t₀) − q⁻.

    RunConfig has no γ(t₀) setting, so this steps the controller directly (same band, task, path).
    """
    q0 = robot.q0.copy()
    configured = build_controller(config, robot, q0)
    controller = FltveController(
        robot.kinematics, q0, dt=config.dt, gain=config.gain, limits=configured.limits, task=configured.task,
        slack0=np.sqrt(np.deg2rad(config.width_deg)),
    )
    path = build_path(config, robot, q0)
    q = np.empty((config.steps + 1, q0.size))
    q[0] = q0
    for k in range(config.steps):
        q[k + 1] = controller.step(path.position(k * config.dt))
    time = np.arange(config.steps + 1) * config.dt
    bounds = [configured.limits.bounds(t) for t in time]
    return _worst(time, q, np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds]))


def _overshoot_diagnostics(coarse: RunResult, robot: Robot, progress: Progress | None) -> dict:
    """Why FLTVE may leave the band at ι = 0.1 s: compare with (10) at the same λ, and with consistent slacks."""
    config = coarse.config
    lam = config.gain / config.dt
    worst = _worst_violation(coarse)
    description = f"continuous reference (10), λ = {lam:g}/s"
    if progress is not None:
        progress(description, 0, 2)
    q_ref = continuous_reference(config, coarse.time, lam=lam, robot=robot)[:, : coarse.q.shape[1]]
    reference = _worst(coarse.time, q_ref, coarse.lower, coarse.upper)
    k, j = int(round(worst["time"] / config.dt)), worst["joint"] - 1
    if progress is not None:
        progress(description, 1, 2)
    consistent = _consistent_slack_run(config, robot)
    if progress is not None:
        progress(description, 2, 2)
    width = np.deg2rad(config.width_deg)
    return {
        "lam": lam,
        "discrete_worst": worst,
        "reference_worst": reference,
        "reference_margin_at_discrete_worst": float(
            max(q_ref[k, j] - coarse.upper[k, j], coarse.lower[k, j] - q_ref[k, j])
        ),
        "discrete_minus_reference_at_worst": float(abs(coarse.q[k, j] - q_ref[k, j])),
        "slack_transient_at_worst": float((1.0 - width) * np.exp(-lam * worst["time"])),
        "consistent_slack_worst": consistent,
    }


def _settling(result: RunResult) -> dict:
    """Start-up error and the time after which e_k stays below 10 × the steady median."""
    errors = result.errors
    above = np.nonzero(errors > 10 * result.metrics.steady_error_median)[0]
    return {
        "max_error": float(np.max(errors)),
        "max_error_time": float(result.time[1 + int(np.argmax(errors))]),
        "settle_time": float(result.time[above[-1] + 1]) if above.size else 0.0,
    }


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
    """Plain words for the ι = 0.1 s overshoot, from :func:`_overshoot_diagnostics`."""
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
    text += (
        f"and the discrete run is {d['discrete_minus_reference_at_worst']:.1e} rad from it at that instant "
        "(the discretisation error at this coarse ι). Started with slacks consistent with the band "
        f"(γ(t₀)² = q⁺ − q(t₀), θ(t₀)² = q(t₀) − q⁻), the worst is {cons['value']:+.1e} rad "
        f"(joint {cons['joint']}, t = {cons['time']:.1f} s)"
    )
    if cons["value"] > 0 and ref["value"] <= 0:
        text += (
            f": smaller, yet still outside, since the exact solution's closest margin ({-ref['value']:.1e} rad) is "
            "smaller than the O(ι⁴) discretisation error at ι = 0.1 s."
        )
    else:
        text += "."
    return text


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


def _save(figure: Figure, destination: Path) -> Path:
    figure.savefig(destination, dpi=120)
    return destination


def plot_arm(result: RunResult, robot: Robot, destination: Path, snapshots: int = 40) -> Path:
    """Fig. 1: (a) the arm at ``snapshots`` instants; (b) end-effector trajectory against l_d."""
    figure = Figure(figsize=(11, 5), layout="constrained")
    ax_arm, ax_ee = figure.subplots(1, 2)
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
    figure = Figure(figsize=(12, 3.2 * rows), layout="constrained")
    axes = np.atleast_1d(figure.subplots(rows, columns, sharex=True)).ravel()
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
    figure.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center", ncols=3)
    return _save(figure, destination)


def plot_joint_sum(fltve: RunResult, conventional: RunResult, destination: Path) -> Path:
    """Fig. 3: (a) Σ η_i(t) of both algorithms; (b) its drift |Σ η(t) − Σ η(t₀)|, log scale."""
    figure = Figure(figsize=(11, 4.2), layout="constrained")
    ax_sum, ax_drift = figure.subplots(1, 2)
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
    figure = Figure(figsize=(11, 8.5), layout="constrained")
    axes = figure.subplots(len(PAPER_DTS), 1, sharex=True)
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


def _figures(runs: dict[str, RunResult], robot: Robot, out_dir: Path, progress: Progress | None) -> dict[str, Path]:
    fltve = runs[run_key("fltve", FIGURE_DT)]
    conventional = runs[run_key("conventional", FIGURE_DT)]
    jobs = {
        "fig1": lambda path: plot_arm(fltve, robot, path),
        "fig2": lambda path: plot_joints(fltve, conventional, path),
        "fig3": lambda path: plot_joint_sum(fltve, conventional, path),
        "fig4": lambda path: plot_errors(runs, path),
    }
    names = {"fig1": "fig1_arm.png", "fig2": "fig2_joints.png", "fig3": "fig3_joint_sum.png", "fig4": "fig4_errors.png"}
    figures = {}
    for done, (key, job) in enumerate(jobs.items()):
        if progress is not None:
            progress("figures", done, len(jobs))
        figures[key] = job(out_dir / names[key])
    if progress is not None:
        progress("figures", len(jobs), len(jobs))
    return figures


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


def _startup_section(runs: dict[str, RunResult]) -> list[str]:
    rest = runs[run_key("fltve", FIGURE_DT)].metrics
    euler = runs["startup/euler"].metrics
    return [
        "## Start-up (unstated in the paper)",
        "",
        "The multistep formulas need z(t₋₁), z(t₋₂), z(t₋₃) and the backward difference needs three past "
        "samples of l_d. Every run here uses the **rest** start-up: the missing z samples repeat z(t₀), and "
        "l̇_d(t_k) is 0 at k = 0, then the first- and second-order backward differences until four samples exist. "
        "Check, FLTVE at ι = 0.01 s with the alternative **euler** start-up (Euler steps until the history is full):",
        "",
        f"- steady median: rest {rest.steady_error_median:.3e} m, euler {euler.steady_error_median:.3e} m;",
        f"- max limit violation: rest {rest.max_limit_violation:+.3e} rad, euler {euler.max_limit_violation:+.3e} rad;",
        f"- max posture drift: rest {rest.max_posture_drift:.1e} rad, euler {euler.max_posture_drift:.1e} rad.",
        "",
        "The steady state does not depend on the choice. The start-up does leave a trace: because l̇_d(t₀) is "
        "unknown online, the first steps are O(ι) off, and the part of that error along the arm's self-motion "
        "(which no layer corrects) stays, so q(t) differs from the continuous solution (10) by O(ι) rather than "
        "O(ι³) (tests/test_reference.py measures both rates). The tracking error is unaffected.",
        "",
    ]


def write_report(
    destination: Path, claims: list[Claim], runs: dict[str, RunResult], figures: dict[str, Path], *, quick: bool, wall_s: float
) -> Path:
    """Write ``report.md``: claims table with verdicts, all runs, figures, start-up, errata."""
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
        "## All runs",
        "",
        *_runs_table(runs),
        "",
        *_startup_section(runs),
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
    """Rerun the paper's Section V and write Figs. 1–4, ``report.md`` and ``results.json``.

    Args:
        out_dir: Output folder (created if missing).
        progress: Called as progress(description, done, total) while it runs; each description
            names one task ("FLTVE (18), ι = 0.01 s", "figures", ...) whose ``done`` grows to ``total``.
        quick: Shorten every run to 8 s (for tests and smoke checks; not the paper's experiment).

    Returns:
        Paths written, the claims table, every run and the diagnostics.
    """
    started = _time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    robot = load_robot("planar6")
    runs = _main_runs(QUICK_DURATION if quick else 80.0, robot, progress)
    runs.update(_extra_runs(quick, robot, progress))
    overshoot = _overshoot_diagnostics(runs[run_key("fltve", 0.1)], robot, progress)
    claims = build_claims(runs, overshoot)
    figures = _figures(runs, robot, out_dir, progress)
    by_key = {c.key: c for c in claims}
    diagnostics = {"overshoot_at_0.1": overshoot, "order_fit": by_key["order"].values}
    wall_s = _time.perf_counter() - started
    results = write_results(out_dir / "results.json", claims, runs, diagnostics, quick=quick, wall_s=wall_s)
    report = write_report(out_dir / "report.md", claims, runs, figures, quick=quick, wall_s=wall_s)
    return ReproduceResult(out_dir, figures, report, results, claims, runs, diagnostics, wall_s)
