"""The runs of ``fltve-lab reproduce``: the paper's, the diagnostics, robustness, formula orders, start-up,
long runs and QP IK, each with the summary its report section and figure read."""

from __future__ import annotations

import numpy as np

from fltve_lab.experiments.common import (
    ALGORITHM_LABELS, FIGURE_DT, FORMULA_DTS, FORMULA_DURATION, FORMULA_NAMES, JOINT_NOISE_LEVELS,
    NOISE_DOMINATES, NU_NOISE_LEVELS, PAPER_DTS, QP_ALGORITHMS, Progress, QUICK_DURATION,
    QUICK_ROBUSTNESS_DURATION, REFERENCE_TOLERANCE, ROBUSTNESS_DT, ROBUSTNESS_DURATION,
    ROBUSTNESS_SEED, SENSITIVITY_DURATION, SENSITIVITY_SCALE, consistent_slack0, fit_order, forward, one_task, run_key,
)
from fltve_lab.formulas import get_formula
from fltve_lab.model.paths import PAPER_PATH_PERIOD
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.cycles import per_cycle
from fltve_lab.run.reference import continuous_history, continuous_reference
from fltve_lab.run.results import RunResult
from fltve_lab.run.simulate import simulate


def paper_runs(
    algorithms: tuple[str, ...], dts: tuple[float, ...], duration: float, robot: Robot, progress: Progress | None
) -> dict[str, RunResult]:
    """The paper's experiment (Section V's RunConfig but the algorithm) with each algorithm at each ι, keyed
    "algorithm@ι": the six Fig. 4 runs (Figs. 1–3 reuse the ι = 0.01 s pair), and QP IK's."""
    runs = {}
    for dt in dts:
        for algorithm in algorithms:
            config = RunConfig(algorithm=algorithm, dt=dt, duration=duration)
            label = f"{ALGORITHM_LABELS[algorithm]}, ι = {dt:g} s"
            runs[run_key(algorithm, dt)] = simulate(config, robot=robot, progress=forward(progress, label))
    return runs


def _extra_runs(quick: bool, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """Sensitivity to the path's size (the start-up check is :func:`startup_study`)."""
    duration = QUICK_DURATION if quick else SENSITIVITY_DURATION
    runs = {}
    for algorithm in ("fltve", "conventional"):
        config = RunConfig(algorithm=algorithm, dt=FIGURE_DT, duration=duration, path_scale=SENSITIVITY_SCALE)
        label = f"path ×{SENSITIVITY_SCALE:g}, {ALGORITHM_LABELS[algorithm]}"
        runs[f"sensitivity/{algorithm}"] = simulate(config, robot=robot, progress=forward(progress, label))
    return runs


def worst_violation(result: RunResult, q: np.ndarray | None = None) -> dict:
    """Where max(q − q⁺, q⁻ − q) peaks over a run: value (rad), time (s), joint (1-based), which bound.

    ``q`` replaces the run's joints (same times and band), e.g. the continuous solution (10).
    """
    q = result.q if q is None else q
    over_upper = q - result.upper
    under_lower = result.lower - q
    violation = np.maximum(over_upper, under_lower)
    k, j = np.unravel_index(int(np.argmax(violation)), violation.shape)
    return {
        "value": float(violation[k, j]),
        "time": float(result.time[k]),
        "joint": int(j + 1),
        "bound": "upper" if over_upper[k, j] >= under_lower[k, j] else "lower",
    }


def _overshoot_diagnostics(coarse: RunResult, robot: Robot, progress: Progress | None) -> tuple[dict, RunResult]:
    """Why FLTVE may leave the band at ι = 0.1 s: compare with (10) at the same λ, and with consistent slacks.

    Returns:
        The diagnostics, and the consistent-slack run (kept in :attr:`ReproduceResult.runs`).
    """
    config = coarse.config
    lam = config.gain / config.dt
    worst = worst_violation(coarse)
    tolerance = REFERENCE_TOLERANCE
    q_ref = one_task(progress, f"continuous reference (10), λ = {lam:g}/s", lambda: continuous_reference(
        config, coarse.time, lam=lam, robot=robot, rtol=tolerance, atol=tolerance))[:, : coarse.q.shape[1]]
    reference = worst_violation(coarse, q_ref)
    k, j = int(round(worst["time"] / config.dt)), worst["joint"] - 1
    label = f"consistent slacks, FLTVE, ι = {config.dt:g} s"
    consistent = config.with_(slack0=consistent_slack0(config.width_deg))
    consistent_run = simulate(consistent, robot=robot, progress=forward(progress, label))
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
        "consistent_slack_worst": worst_violation(consistent_run),
    }, consistent_run


def settling(result: RunResult) -> dict:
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
        report = None if progress is None else (lambda done, _total, base=finished: progress(description, base + done, total))
        runs[key] = simulate(config, robot=robot, progress=report)
        finished += config.steps
    if progress is not None:
        progress(description, total, total)
    return runs


def noise_key(algorithm: str, kind: str, level: float) -> str:
    """Key of a robustness run in :attr:`ReproduceResult.runs`, e.g. ``"noise/fltve/joint=1e-06"`` (``kind``
    "joint": σ_q, "nu": σ_ν); level 0 gives the shared noise-free run ``"noise/<algorithm>/none"``."""
    return f"noise/{algorithm}/none" if level == 0 else f"noise/{algorithm}/{kind}={level:g}"


def formula_key(formula: str, dt: float) -> str:
    """Key of a formula-order run in :attr:`ReproduceResult.runs`, e.g. ``"formula/euler@0.01"``."""
    return f"formula/{formula}@{dt:g}"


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
    """The robustness runs (both algorithms, ι = 0.01 s, seed 0, each noise kind alone) and their summary
    (the paper's stated future work, Sec. VI)."""
    duration = QUICK_ROBUSTNESS_DURATION if quick else ROBUSTNESS_DURATION
    base = RunConfig(dt=ROBUSTNESS_DT, duration=duration, seed=ROBUSTNESS_SEED)
    configs = {}
    for algorithm in ("fltve", "conventional"):
        for kind, levels, field in (("joint", JOINT_NOISE_LEVELS, "joint_noise_std"), ("nu", NU_NOISE_LEVELS, "nu_noise_std")):
            for level in levels:
                configs[noise_key(algorithm, kind, level)] = base.with_(algorithm=algorithm, **{field: level})
    joint = {k: c for k, c in configs.items() if c.nu_noise_std == 0}
    nu = {k: c for k, c in configs.items() if k not in joint}
    runs = _sweep(joint, robot, "robustness: joint noise σ_q", progress)
    runs.update(_sweep(nu, robot, "robustness: ν noise σ_ν", progress))
    summary = {
        "dt": ROBUSTNESS_DT,
        "duration": duration,
        "seed": ROBUSTNESS_SEED,
        "noise_dominates_factor": NOISE_DOMINATES,
        "joint": _noise_summary(runs, "joint", JOINT_NOISE_LEVELS),
        "nu": _noise_summary(runs, "nu", NU_NOISE_LEVELS),
    }
    return runs, summary


def _formula_orders(robot: Robot, progress: Progress | None) -> tuple[dict[str, RunResult], dict]:
    """Steady error against ι (:data:`FORMULA_DTS`, h = 0.1) for each formula inside FLTVE, the fitted slopes and
    the expected ones."""
    configs = {formula_key(name, dt): RunConfig(formula=name, dt=dt, duration=FORMULA_DURATION)
               for name in FORMULA_NAMES for dt in FORMULA_DTS}
    runs = _sweep(configs, robot, "formula orders: steady error vs ι", progress)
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
            "settle_time": [settling(r)["settle_time"] for r in results],
            "max_limit_violation": [r.metrics.max_limit_violation for r in results],
            "failures": [r.failure for r in results if r.failure],
        }
    return runs, summary


# ------------------------------------------------------------------ start-up

STARTUP_DTS = (0.1, 0.01)
STARTS = ("rest", "euler", "history of (10)")
CONVERGENCE_DTS = (0.01, 0.005, 0.0025)
CONVERGENCE_LAM = 10.0
CONVERGENCE_TIME = 2.0


def _startup_run(config: RunConfig, start: str, robot: Robot) -> RunResult:
    if start == "euler":
        return simulate(config.with_(startup="euler"), robot=robot)
    if start == "history of (10)":
        return simulate(config, robot=robot, history=continuous_history(config, robot=robot))
    return simulate(config, robot=robot)


def startup_study(robot: Robot, duration: float, progress: Progress | None = None) -> dict:
    """What the start-up does to the paper's run: "rest" against starts consistent with (10).

    The multistep formulas need z(t₋₁…t₋₃) and the backward difference l_d(t₋₁…t₋₃); the paper does
    not say where they come from. :data:`STARTS` ("rest", the default; "euler"; z and l_d at t₋₁…t₋₃
    from (10) integrated backward, :func:`fltve_lab.run.reference.continuous_history`) are compared at
    :data:`STARTUP_DTS`, with the paper's slacks and with slacks consistent with the band: worst margin
    and steady error of each. The convergence of q_ι(2 s) to (10) at λ = 10/s as ι halves shows which
    part of "rest" makes the joints converge at first order only
    (:func:`~fltve_lab.experiments.report.startup_section`).
    """
    description = "start-up study"
    consistent = consistent_slack0(RunConfig().width_deg)  # the paper's band, ±15°
    cases = [(dt, slack0, start) for dt in STARTUP_DTS for slack0 in (1.0, consistent) for start in STARTS]
    total = len(cases) + 3
    if progress is not None:
        progress(description, 0, total)
    table = []
    for done, (dt, slack0, start) in enumerate(cases, 1):
        result = _startup_run(RunConfig(dt=dt, duration=duration, slack0=slack0), start, robot)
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


def startup_row(study: dict, dt: float, start: str, consistent: bool = False) -> dict:
    """The row of ``study["table"]`` for ι, start and slack start."""
    slack0 = study["consistent_slack0"] if consistent else 1.0
    return next(r for r in study["table"] if r["dt"] == dt and r["start"] == start and r["slack0"] == slack0)


# ------------------------------------------------------------------ long runs

CYCLES = 20
"""Periods of the paper's path per long run: 20 × 48 s = 960 s, 96 000 steps at ι = 0.01 s."""

HOME_GAIN = 0.1
"""c in 1/s of the repeatable variant in the study (a tenth of λ = 10/s: slow beside the tracking)."""


def long_run_study(
    robot: Robot, progress: Progress | None = None, cycles: int = CYCLES
) -> tuple[dict[str, RunResult], dict]:
    """Is FLTVE's self-motion repeatable, and the remedy: both long runs and their per-cycle summary.

    The paper runs 80 s; its path repeats every P = 48 s. FLTVE (18) runs ``cycles`` periods on the
    paper's settings (ι = 0.01 s, h = 0.1, band ±15°, posture on) with the paper's minimum-norm step
    (home gain c = 0) and with the repeatable variant ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0],
    c = :data:`HOME_GAIN`: the repetitive-motion-planning criterion, minimise ½‖q̇ + c (q − q(t₀))‖² subject
    to the equality rows (Y. Zhang, D. Guo, B. Cai, K. Chen, "Remedy scheme and theoretical analysis of
    joint-angle drift phenomenon for redundant robot manipulators", Robotics and Computer-Integrated
    Manufacturing, 2011; the drift of pseudoinverse control itself: Klein and Huang, IEEE SMC, 1983).
    The pull acts only within the solution set of W ż = ν, so tracking, limits and posture are solved
    exactly as before. Per cycle: :func:`fltve_lab.run.cycles.per_cycle`.
    """
    runs: dict[str, RunResult] = {}
    duration = cycles * PAPER_PATH_PERIOD
    paper = RunConfig(duration=duration)
    configs = {"long/paper": paper, f"long/home_gain={HOME_GAIN:g}": paper.with_(home_gain=HOME_GAIN)}
    summary: dict = {"period_s": PAPER_PATH_PERIOD, "cycles": cycles, "dt": paper.dt, "gain": paper.gain,
                     "home_gain": HOME_GAIN, "schemes": {}}
    for key, config in configs.items():
        label = "long run, paper's step" if config.home_gain == 0 else f"long run, home gain {config.home_gain:g}/s"
        runs[key] = result = simulate(config, robot=robot, progress=forward(progress, label))
        figures = per_cycle(result.q, result.lower, result.upper, config.dt, PAPER_PATH_PERIOD)
        outside = np.nonzero(figures.worst_margin > 0)[0]
        summary["schemes"][key] = {
            "home_gain": config.home_gain,
            "joint_change": figures.joint_change.tolist(),
            "worst_margin": figures.worst_margin.tolist(),
            "first_cycle_outside": int(outside[0] + 1) if outside.size else None,
            "cycle_change": result.cycles.cycle_change,
            "steady_error_median": result.metrics.steady_error_median,
            "max_limit_violation": result.metrics.max_limit_violation,
            "max_posture_drift": result.metrics.max_posture_drift,
            "failure": result.failure,
        }
    return runs, summary


# ------------------------------------------------------------------ FLTVE vs QP IK

EXPECTED_SLOPES = {"fltve": 4, "conventional": 4, "qp": 2}
"""Slopes of the steady error in ι at fixed h, stated before measuring: QP IK's step is first order (Euler),
so O(ι²) against O(ι⁴); it holds the band and the posture as hard constraints (:func:`qp_summary`)."""


def qp_summary(runs: dict[str, RunResult], dts: tuple[float, ...]) -> dict:
    """FLTVE (18), conventional (19) and QP-based IK on the paper's experiment, per algorithm: lists over
    ``dts`` (steady error, worst limit margin, posture drift, ``step_us``) and the slopes of the error in ι,
    against :data:`EXPECTED_SLOPES` (:func:`~fltve_lab.experiments.report.qp_section` states the verdicts).

    Args:
        runs: reproduce's runs, with "fltve@ι", "conventional@ι" and "qp@ι" for every ι.
        dts: The sampling gaps, largest first.
    """
    summary: dict = {"dts": list(dts)}
    for algorithm in QP_ALGORITHMS:
        results = [runs[run_key(algorithm, dt)] for dt in dts]
        errors = [r.metrics.steady_error_median for r in results]
        summary[algorithm] = {
            "label": ALGORITHM_LABELS[algorithm],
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
