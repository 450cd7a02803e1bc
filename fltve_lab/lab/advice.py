"""What the page says when FLTVE leaves its band, and presets known to stay inside it.

FLTVE (18) keeps q⁻ ≤ q ≤ q⁺ only while tracking l_d(t) and the layer-4 task can both be met
inside the band: W⁺ν is the minimum-norm solution, and with no exact one it trades the limits
away. The paper's own path at ±15° with the posture task is such a feasible case; the circle at
±15° is not (:func:`band_exit_advice`).

A band lost after whole periods of a feasible path is another matter: FLTVE's minimum-norm steps
are not repeatable, so the joints end elsewhere after every period (:mod:`fltve_lab.run.cycles`),
and on the paper's path the band that held for 80 s is lost after about seven periods (6 minutes
at speed 1). That is not the limit layers failing but the self-motion wandering; the remedy is
the home gain c (``FltveController.home_gain``, :func:`band_loss_notice`).

The :data:`PRESETS` were measured with the core (``fltve-lab run --duration 120``, planar6,
ι = 0.01 s, h = 0.1; their ``margin_deg`` is the worst max(q − q⁺, q⁻ − q) over the run, negative =
inside; for contrast: circle ±15° posture on +20.7°, ±20° posture on +6.0°, ±15° posture off
+0.003°). ``tests/test_lab_lecturer.py`` re-runs every preset and checks it stays inside.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from fltve_lab.lab.settings import TARGET_PATH, LabSettings
from fltve_lab.lab.snapshot import LabSnapshot

__all__ = ["Preset", "PRESETS", "band_exit_advice", "keep_h_lam", "BandLoss", "band_loss_notice",
           "SUGGESTED_HOME_GAIN"]


class Preset(NamedTuple):
    """Settings known to keep FLTVE inside its band on the planar arms: a lab path, the band's
    half-width (°), the posture task on or off, and the worst margin measured over 120 s (°,
    negative = inside)."""

    path: str
    width_deg: float
    posture: bool
    margin_deg: float

    def changes(self) -> dict:
        """Settings changes that apply it (the posture choice replaces any other task)."""
        return {"path": self.path, "width_deg": self.width_deg, "posture": self.posture, "task": None}


PRESETS: dict[str, Preset] = {
    "paper's experiment: ±15°, posture on": Preset("paper", 15.0, True, -0.0007),
    "circle: ±45°, posture on": Preset("circle", 45.0, True, -0.79),
    "circle: ±20°, posture off": Preset("circle", 20.0, False, -0.25),
}
"""Page label → preset (planar arms; see the module docstring for how they were measured)."""


def band_exit_advice(snapshot: LabSnapshot, settings: LabSettings) -> str | None:
    """One paragraph when FLTVE has left its band during this run, else None.

    Says by how much, why (tracking plus the layer-4 task cannot be met inside this band, or
    the band moves/shrinks), and what would help (a wider band, the task off, a preset).
    """
    fltve = snapshot.arms[0]
    if fltve.failure is not None or not (fltve.max_violation > 0.0):
        return None
    out = math.degrees(fltve.max_violation)
    has_task = snapshot.task.A.shape[0] > 0
    task = "the layer-4 task" if snapshot.task.name != "posture" else "the posture task"
    why = (f"**FLTVE left its ±{settings.width_deg:g}° band** (by up to {out:.2f}° this run): "
           f"the path{' plus ' + task if has_task else ''} cannot be met inside this band, so the "
           "minimum-norm solution W⁺ν gives up some limit.")
    helps = [f"a wider band (Limit width > {settings.width_deg:g}°)"]
    if has_task:
        helps.append(f"{task} off")
    if settings.limits != "constant":
        helps.append("a constant band (the moving band narrows what is reachable)")
    if settings.path == TARGET_PATH:
        helps.append("a target closer to the arm's start")
    presets = ([label for label, preset in PRESETS.items() if preset.path == settings.path]
               if snapshot.robot.planar else [])
    line = f"{why} What would help: {', or '.join(helps)}."
    if presets:
        line += " Known to stay inside: Preset " + " or ".join(f"“{label}”" for label in presets) + "."
    return line


def keep_h_lam(h: float, dt: float, lam_range: tuple[float, float, float]) -> tuple[float, bool]:
    """λ = h/ι on the λ slider's grid and range, and whether it had to be clamped.

    The paper varies ι at a fixed h = λι (0.1); keeping λ instead would turn h = 0.1 at
    ι = 0.01 s into h = 1 at ι = 0.1 s, where both controllers diverge in under a second.
    """
    low, high, step = lam_range
    lam = low + step * round((h / dt - low) / step)
    clamped = min(max(lam, low), high)
    return float(clamped), clamped != lam or not math.isclose(lam, h / dt, rel_tol=1e-9)


SUGGESTED_HOME_GAIN = 0.1
"""c in 1/s the notice suggests: on the paper's settings it keeps the band over 20 periods."""


class BandLoss(NamedTuple):
    """When FLTVE first left its band.

    Attributes:
        time: Simulated time of the batch in which it happened, seconds.
        cycles: Completed periods of the path by then (None: the path has no period).
        cycle_change: ‖q(t_c) − q(t_c − P)‖_∞ of the last completed period, radians, or None.
        home_gain: c in 1/s in force at that time.
    """

    time: float
    cycles: int | None
    cycle_change: float | None
    home_gain: float


def band_loss_notice(loss: BandLoss | None) -> str | None:
    """The status line for a band lost after at least one full period, else None.

    A band lost within the first period (a start-up transient, a bad gain, a narrow band) is
    left to the margin readout; after whole periods with a joint change per period it is the
    self-motion's drift, and the notice points at the remedy.
    """
    if loss is None or not loss.cycles or loss.cycle_change is None:
        return None
    head = (f"FLTVE left its band at t = {loss.time:.0f} s, after {loss.cycles} periods of the path: this is drift of "
            f"the self-motion, not the limit layers failing. Its joints end {loss.cycle_change:.1e} rad elsewhere "
            "after each period")
    if loss.home_gain == 0:
        return (head + " (minimum-norm steps are not repeatable: a closed path in task space need not close in joint "
                f"space). Remedy: set **home gain c** > 0 (e.g. {SUGGESTED_HOME_GAIN:g}/s) to pull the self-motion toward "
                "q(t₀), then Reset.")
    return head + f" even with home gain c = {loss.home_gain:g}/s: try a larger c, then Reset."
