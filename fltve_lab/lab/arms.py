"""One controller of the lab at run time: its failure, its bookkeeping and its view for the page.

The worst margin to the band and the task drift count every step, not only the displayed ones:
the steps of a tick are batched and folded (:meth:`ArmRun.fold`) before anything reads them.
"""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.control.controllers import MultistepController
from fltve_lab.lab.advice import BandLoss, band_loss_notice
from fltve_lab.lab.snapshot import ArmView, TaskView
from fltve_lab.model.limits import JointLimits
from fltve_lab.run.cycles import CycleTracker
from fltve_lab.run.results import compute_metrics
from fltve_lab.run.simulate import sample_bounds

__all__ = ["ArmRun", "ARM_LABELS", "MAX_BATCH", "limit_tolerance"]

ARM_LABELS = {"fltve": "FLTVE (18)", "conventional": "conventional (19)", "qp": "QP IK (pink)"}

MAX_BATCH = 4096
"""Rows of the per-arm fold buffer (steps between two margin / drift folds)."""


def limit_tolerance(half_width: float) -> float:
    """Distance from a limit (rad) within which a joint counts as "at the limit" in the scene.

    One degree, or a tenth of the half width for narrow bands, so FLTVE pressing on a limit
    shows up while a joint merely near the middle does not.
    """
    return min(math.radians(1.0), 0.1 * half_width)


class ArmRun:
    """Runtime of one controller (touched by the thread that ticks the engine only).

    Args:
        name: "fltve", "conventional" or "qp".
        controller: The controller, built by the core from the run's config.
        q0: q(t₀) (rad).
        batch: Rows of the fold buffer.
        period: The path's period (s), for the joint change per cycle; None if it has none.

    Attributes:
        failure: Why the controller is paused (shown in the page), or None while it steps.
        cycles: Joint change per period of the path.
        band_loss: When this arm first left its band, or None.
        batch, batch_time, batch_count: q(t_k) and t_k of the steps not folded yet.
        max_violation: Worst excess over the band so far (rad; negative: the smallest margin).
        max_drift: Worst |w·q − w·q(t_task)| so far.
        task_reference: w·q when the task was set (t₀ or a change).
    """

    def __init__(self, name: str, controller: MultistepController, q0: np.ndarray, batch: int,
                 period: float | None = None):
        self.name = name
        self.controller = controller
        self.failure: str | None = None
        self.cycles = CycleTracker(controller.dt, period, q0)  # joint change per period of the path
        self.band_loss: BandLoss | None = None  # when this arm first left its band
        self.q0_sum = float(np.sum(q0))
        self.batch = np.empty((batch, q0.size))
        self.batch_time = np.empty(batch)
        self.batch_count = 0
        self.max_violation = -math.inf
        self.max_drift = 0.0
        self.task_reference = self.q0_sum  # w·q when the task was set (t₀ or a change)

    @property
    def alive(self) -> bool:
        """Whether the controller still steps."""
        return self.failure is None

    def fold(self, band: JointLimits, n: int, weights: np.ndarray) -> None:
        """Fold the batch of q(t_k) into the run's worst margin and task drift (every step
        counts), against the band at each step's own time."""
        count = self.batch_count
        if count == 0:
            return
        q = self.batch[:count]
        lower, upper = sample_bounds(band, self.batch_time[:count], n)
        if np.all(weights == 1.0):  # Σq: the core's posture drift
            metrics = compute_metrics(q, lower, upper, np.empty(0), reference_sum=self.task_reference)
            drift = metrics.max_posture_drift
        else:
            metrics = compute_metrics(q, lower, upper, np.empty(0))
            drift = float(np.max(np.abs(q @ weights - self.task_reference)))
        self.max_violation = max(self.max_violation, metrics.max_limit_violation)
        self.max_drift = max(self.max_drift, drift)
        if self.max_violation > 0 and self.band_loss is None:
            cycles = self.cycles.metrics
            home_gain = getattr(self.controller, "home_gain", 0.0)
            self.band_loss = BandLoss(float(self.batch_time[count - 1]), cycles.cycles, cycles.cycle_change, home_gain)
        self.batch_count = 0

    def view(self, kinematics, n: int, lower: np.ndarray, upper: np.ndarray, task: TaskView,
             tolerance: float, target: np.ndarray) -> ArmView:
        """The controller as the page shows it now, against the band [lower, upper] (rad) and
        the desired point ``target``; ``tolerance`` is :func:`limit_tolerance` of the band."""
        controller = self.controller
        state = controller.state
        q = state[:n].copy()
        position = kinematics.position(q)
        margin_upper, margin_lower = upper - q, q - lower
        violation = -np.minimum(margin_upper, margin_lower)
        margin = float(np.max(violation))
        drift = abs(float(task.weights @ q) - self.task_reference)
        fltve = state.size == 3 * n
        return ArmView(
            name=self.name,
            label=ARM_LABELS[self.name],
            state=state,
            q=q,
            link_points=kinematics.link_points(q),
            position=position,
            error=float(np.linalg.norm(position - target)),
            margin=margin,
            margin_upper=margin_upper,
            margin_lower=margin_lower,
            slack_upper=state[n : 2 * n].copy() if fltve else None,
            slack_lower=state[2 * n :].copy() if fltve else None,
            drift=drift,
            max_violation=max(self.max_violation, margin),
            max_drift=max(self.max_drift, drift),
            at_limit=violation > -tolerance,
            beyond=violation > 0,
            steps=controller.step_index,
            failure=self.failure,
            cycles=self.cycles.metrics,
            notice=band_loss_notice(self.band_loss) if fltve else None,
        )
