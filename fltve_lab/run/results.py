"""The record of a run: its traces (:class:`RunResult`), metrics and trace files.

A run of duration T at sampling gap ι takes K = round(T/ι) steps. After step k (k = 0 … K−1)
the tracking error is e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖, the paper's Fig. 4 quantity.
The metrics (:class:`RunMetrics`) are defined as follows:

* ``steady_error_median`` / ``steady_error_max``: median and max of the last half of the K errors;
* ``max_limit_violation``: max over k = 0 … K and joints of max(q − q⁺, q⁻ − q); positive means
  a joint left its band, negative is the closest approach (the worst margin);
* ``max_posture_drift``: max_k |Σq(t_k) − Σq(t₀)|, the last link's angle drift of a planar arm.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path as FilePath
from typing import NamedTuple

import numpy as np

from fltve_lab.errors import ConfigurationError
from fltve_lab.run.config import RunConfig
from fltve_lab.run.cycles import CycleMetrics

__all__ = ["RunMetrics", "RunResult", "compute_metrics", "jsonable", "save_trace"]


class RunMetrics(NamedTuple):
    """Summary of a run (see the module docstring for definitions)."""

    steps: int
    steady_error_median: float
    steady_error_max: float
    max_limit_violation: float
    max_posture_drift: float


@dataclass
class RunResult:
    """Traces of a run, all sampled at t_k = k ι for k = 0 … K (errors: k = 1 … K).

    Attributes:
        config: The settings.
        robot_name: The robot's name.
        time: t_k, shape (K+1,), seconds.
        q: Joint angles, shape (K+1, n), radians.
        slack_upper, slack_lower: γ(t_k), θ(t_k), shape (K+1, n), or None for the conventional controller.
        lower, upper: q⁻(t_k), q⁺(t_k), shape (K+1, n).
        desired: l_d(t_k), shape (K+1, m).
        actual: f(q(t_k)), shape (K+1, m).
        errors: e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖, shape (K,).
        metrics: :class:`RunMetrics`.
        wall_s: Wall time of the stepping loop alone, seconds.
        step_us: Median wall time of one controller step, microseconds.
        failure: None, or why the run stopped early (the traces end at the last good state).
        cycles: Completed periods of a periodic path and the joint change over the last one
            (:mod:`fltve_lab.run.cycles`); both None for a path without a period.
    """

    config: RunConfig
    robot_name: str
    time: np.ndarray
    q: np.ndarray
    slack_upper: np.ndarray | None
    slack_lower: np.ndarray | None
    lower: np.ndarray
    upper: np.ndarray
    desired: np.ndarray
    actual: np.ndarray
    errors: np.ndarray
    metrics: RunMetrics
    wall_s: float
    step_us: float
    failure: str | None = None
    cycles: CycleMetrics = CycleMetrics(None, None)

    def summary(self) -> dict:
        """Settings and metrics as one JSON-friendly dict (the `run --json` object)."""
        # Strict JSON: a run that failed at its first step has NaN timings/metrics, sent as null.
        return jsonable({
            "settings": self.config.to_dict(), "robot": self.robot_name, **self.metrics._asdict(),
            "wall_s": self.wall_s, "step_us": self.step_us, "failure": self.failure,
            "cycles": self.cycles.cycles, "cycle_change": self.cycles.cycle_change,
        })


def jsonable(value):
    """``value`` for strict JSON: numpy numbers as Python ones, NaN and ±inf as None, tuples as lists."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def compute_metrics(
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    errors: np.ndarray,
    *,
    reference_sum: float | None = None,
) -> RunMetrics:
    """Metrics of a run from its traces (definitions in the module docstring).

    Args:
        q, lower, upper: q(t_k), q⁻(t_k), q⁺(t_k), each of shape (K+1, n).
        errors: e_k, shape (K,).
        reference_sum: Σq(t₀) for the posture drift; None takes the first row of ``q`` (a
            caller with a window of a longer run passes the run's own).
    """
    steps = len(errors)
    steady = errors[steps // 2 :] if steps else np.array([np.nan])
    violation = np.maximum(q - upper, lower - q)
    joint_sum = q.sum(axis=1)
    reference = joint_sum[0] if reference_sum is None else reference_sum
    return RunMetrics(
        steps=steps,
        steady_error_median=float(np.median(steady)),
        steady_error_max=float(np.max(steady)),
        max_limit_violation=float(np.max(violation)),
        max_posture_drift=float(np.max(np.abs(joint_sum - reference))),
    )


def save_trace(result: RunResult, destination: str | FilePath) -> FilePath:
    """Write a run's traces with its settings to .csv or .npz.

    CSV: a first comment line ``# settings: {json}``, then one row per t_k with columns
    t, q1…qn, lower1…, upper1…, desired_x…, actual_x…, error (the error of the step that
    reached t_k; empty at t₀), and gamma1…, theta1… for FLTVE.

    Raises:
        ConfigurationError: The suffix is neither .csv nor .npz.
    """
    destination = FilePath(destination)
    settings = json.dumps(result.summary())
    n = result.q.shape[1]
    m = result.desired.shape[1]
    axes = "xyz"[:m] if m <= 3 else [str(i) for i in range(m)]
    columns: dict[str, np.ndarray] = {"t": result.time}
    for prefix, values in (("q", result.q), ("lower", result.lower), ("upper", result.upper)):
        for i in range(n):
            columns[f"{prefix}{i + 1}"] = values[:, i]
    for prefix, values in (("desired_", result.desired), ("actual_", result.actual)):
        for i in range(m):
            columns[f"{prefix}{axes[i]}"] = values[:, i]
    columns["error"] = np.concatenate([[np.nan], result.errors])
    if result.slack_upper is not None:
        for prefix, values in (("gamma", result.slack_upper), ("theta", result.slack_lower)):
            for i in range(n):
                columns[f"{prefix}{i + 1}"] = values[:, i]
    if destination.suffix == ".npz":
        np.savez_compressed(destination, settings=np.array(settings), **columns)
    elif destination.suffix == ".csv":
        with destination.open("w", newline="") as handle:
            handle.write(f"# settings: {settings}\n")
            writer = csv.writer(handle)
            writer.writerow(columns)
            table = np.column_stack(list(columns.values()))
            for row in table:
                writer.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
    else:
        raise ConfigurationError(f"--out must end in .csv or .npz, got {destination.name!r}")
    return destination
