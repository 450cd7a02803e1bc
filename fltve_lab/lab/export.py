""""Download run": the recorded window of every controller as CSV, in the headless format.

The download is a zip of ``fltve.csv`` and one CSV per baseline (``conventional.csv``,
``qp.csv``), each written by :func:`fltve_lab.run.results.save_trace` (its ``# settings: {json}``
line, then one row per sample), so a lab run and a ``fltve-lab run`` trace read the same way,
plus ``lab.json`` with the lab's own settings and, in its ``notes`` (:data:`_NOTES`), how the
rows and metrics differ from a headless trace's: the recorded window of 60 s (the band at each
row), metrics over every step since t₀, the duration the lab ran, no step timing.
"""

from __future__ import annotations

import io
import json
import tempfile
import zipfile
from dataclasses import asdict
from pathlib import Path

from fltve_lab.lab.snapshot import RecordedRun
from fltve_lab.run.results import save_trace

__all__ = ["export_zip", "EXPORT_NAME"]

EXPORT_NAME = "fltve-lab-run.zip"

# The one statement of how a lab trace differs (the band at each row moves for a moving band).
_NOTES = (
    "Rows are recorded samples every max(dt, 0.01 s) over the last 60 s of simulated time. "
    "'error' is |f(q(t)) - l_d(t)| at each row (empty on the first row). "
    "max_limit_violation and max_posture_drift cover every step since t0; "
    "the steady errors cover the last half of the recorded samples. "
    "The settings line's duration is the simulated time the lab ran; step_us and wall_s are null "
    "(a lab step's wall time is shared by both controllers and the lab's bookkeeping)."
)


def export_zip(run: RecordedRun) -> bytes:
    """The zip the page offers: one CSV per controller and ``lab.json``."""
    buffer = io.BytesIO()
    with tempfile.TemporaryDirectory(prefix="fltve-lab-") as folder, zipfile.ZipFile(
        buffer, "w", compression=zipfile.ZIP_DEFLATED
    ) as archive:
        for result in run.arms:
            path = save_trace(result, Path(folder) / f"{result.config.algorithm}.csv")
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
