""""Download run": the recorded window of both controllers as CSV, in the headless format.

The download is a zip of ``fltve.csv`` and ``conventional.csv``, each written by
:func:`fltve_lab.run.results.save_trace` (its ``# settings: {json}`` line, then one row per sample),
so a lab run and a ``fltve-lab run`` trace read the same way, plus ``lab.json`` with the lab's
own settings. Differences from a headless trace, stated in ``lab.json``:

* rows are the recorded samples, every max(ι, 0.01 s), of the last 60 s of simulated time,
  with the band q±(t) at each row (it moves for the shrinking and oscillating bands);
* the ``error`` column is ‖f(q(t)) − l_d(t)‖ at each row (empty on the first kept row);
* ``max_limit_violation`` and ``max_posture_drift`` cover every step since t₀, the steady
  errors only the recorded samples (last half of them), ``steps`` counts every step;
* the settings line's ``duration`` is the simulated time the lab ran (not the headless
  default of 80 s), and ``step_us`` and ``wall_s`` are null: the lab's stepping time is shared by
  both controllers and its bookkeeping, not one controller's step (``fltve-lab run`` measures that).
"""

from __future__ import annotations

import io
import json
import math
import tempfile
import zipfile
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from fltve_lab.lab.snapshot import ArmRecord, RecordedRun
from fltve_lab.run.results import RunMetrics, RunResult, compute_metrics, save_trace

__all__ = ["run_result", "export_zip", "EXPORT_NAME"]

EXPORT_NAME = "fltve-lab-run.zip"

_NOTES = (
    "Rows are recorded samples every max(dt, 0.01 s) over the last 60 s of simulated time. "
    "'error' is |f(q(t)) - l_d(t)| at each row (empty on the first row). "
    "max_limit_violation and max_posture_drift cover every step since t0; "
    "the steady errors cover the last half of the recorded samples. "
    "The settings line's duration is the simulated time the lab ran; step_us and wall_s are null "
    "(a lab step's wall time is shared by both controllers and the lab's bookkeeping)."
)


def run_result(run: RecordedRun, arm: ArmRecord) -> RunResult:
    """One controller's recorded window as a :class:`RunResult` (for ``save_trace``)."""
    rows = run.time.shape[0]
    lower, upper = run.lower, run.upper
    errors = arm.error[1:]
    sampled = compute_metrics(arm.q, lower, upper, errors, reference_sum=float(np.sum(run.q0))) if rows else None
    metrics = RunMetrics(
        steps=arm.steps,
        steady_error_median=sampled.steady_error_median if sampled else math.nan,
        steady_error_max=sampled.steady_error_max if sampled else math.nan,
        max_limit_violation=arm.max_violation,
        max_posture_drift=arm.max_drift,
    )
    config = replace(arm.config, duration=run.steps * run.settings.dt)  # what the lab ran, not a default
    return RunResult(
        config=config,
        robot_name=run.robot_name,
        time=run.time,
        q=arm.q,
        slack_upper=arm.slack_upper,
        slack_lower=arm.slack_lower,
        lower=lower,
        upper=upper,
        desired=run.desired,
        actual=arm.actual,
        errors=errors,
        metrics=metrics,
        wall_s=math.nan,  # the lab's wall time is both controllers' and its bookkeeping's
        step_us=math.nan,
        failure=arm.failure,
    )


def export_zip(run: RecordedRun) -> bytes:
    """The zip the page offers: ``fltve.csv``, ``conventional.csv`` and ``lab.json``."""
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="fltve-lab-") as folder, zipfile.ZipFile(
        buffer, "w", compression=zipfile.ZIP_DEFLATED
    ) as archive:
        for arm in run.arms:
            path = save_trace(run_result(run, arm), Path(folder) / f"{arm.name}.csv")
            archive.write(path, arcname=path.name)
        lab = {
            "lab_settings": asdict(run.settings),
            "h": run.settings.gain,
            "robot": run.robot_name,
            "path_scale": run.path_scale,
            "q0": run.q0.tolist(),
            "time": run.steps * run.settings.dt,
            "notes": _NOTES,
        }
        archive.writestr("lab.json", json.dumps(lab, indent=2))
    return buffer.getvalue()
