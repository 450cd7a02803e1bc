"""The runs of ``fltve-lab reproduce``: the paper's, the diagnostics, robustness and formula orders."""

from __future__ import annotations

import numpy as np

from fltve_lab.experiments.common import (
    ALGORITHM_LABELS, FIGURE_DT, FORMULA_DTS, FORMULA_DURATION, FORMULA_NAMES, JOINT_NOISE_LEVELS,
    NOISE_DOMINATES, NU_NOISE_LEVELS, PAPER_DTS, Progress, QUICK_DURATION,
    QUICK_ROBUSTNESS_DURATION, REFERENCE_TOLERANCE, ROBUSTNESS_DT, ROBUSTNESS_DURATION,
    ROBUSTNESS_SEED, SENSITIVITY_DURATION, SENSITIVITY_SCALE, consistent_slack0, fit_order, forward, one_task, run_key,
)
from fltve_lab.formulas import get_formula
from fltve_lab.run.reference import continuous_reference
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.results import RunResult
from fltve_lab.run.simulate import simulate


def _main_runs(duration: float, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """The six Fig. 4 runs (Figs. 1–3 reuse the ι = 0.01 s pair)."""
    runs = {}
    for dt in PAPER_DTS:
        for algorithm in ("fltve", "conventional"):
            config = RunConfig(algorithm=algorithm, dt=dt, duration=duration)
            label = f"{ALGORITHM_LABELS[algorithm]}, ι = {dt:g} s"
            runs[run_key(algorithm, dt)] = simulate(config, robot=robot, progress=forward(progress, label))
    return runs


def _extra_runs(quick: bool, robot: Robot, progress: Progress | None) -> dict[str, RunResult]:
    """Sensitivity to the path's size (the start-up check is :func:`fltve_lab.experiments.startup.startup_study`)."""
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
            "settle_time": [settling(r)["settle_time"] for r in results],
            "max_limit_violation": [r.metrics.max_limit_violation for r in results],
            "failures": [r.failure for r in results if r.failure],
        }
    return runs, summary
