"""The step of a multistep controller whose increment is not compiled (QP-based IK on pink).

FLTVE (18) and the conventional step (19) compute their increment ι ż_k in the compiled kernels
(:class:`fltve_lab.control.step_engine.StepEngine`). A controller whose increment comes from a
library (pink's QP, :mod:`fltve_lab.control.qp_ik`) owns an :class:`IncrementEngine`: the same
step state, priming, online l̇_d, multistep update, divergence checks and messages
(:func:`fltve_lab.numerics.multistep.commit`), with the increment a Python callable.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from fltve_lab.control.step_engine import StepEngine
from fltve_lab.errors import DivergenceError
from fltve_lab.formulas import Formula
from fltve_lab.model.kinematics import Kinematics
from fltve_lab.numerics.multistep import backward_difference
from fltve_lab.numerics.state import step_counters

if TYPE_CHECKING:  # pragma: no cover - annotations only: the controllers import this module
    from fltve_lab.control.controllers import MultistepController

__all__ = ["IncrementEngine"]

Increment = Callable[[np.ndarray, float, np.ndarray, np.ndarray], np.ndarray]
"""increment(z_k as measured, t_k, l_d(t_k), l̇_d(t_k)) → ι ż_k."""


class IncrementEngine(StepEngine):
    """A :class:`StepEngine` whose increment ι ż_k is ``increment`` (called in Python every step).

    Args:
        kinematics: The arm (only its sizes are used here).
        formula: The multistep formula.
        startup: "rest" or "euler".
        dt: Sampling gap ι in seconds (for the backward difference).
        increment: The controller's ι ż_k (see :data:`Increment`).
    """

    def __init__(self, kinematics: Kinematics, formula: Formula, startup: str, dt: float, increment: Increment):
        self.dt = float(dt)
        self.increment = increment
        super().__init__(kinematics, formula, startup)
        self.planar = False  # the increment is Python: never a compiled whole-run loop

    def target_rate(self, target: np.ndarray) -> np.ndarray:
        """l̇_d(t_k) by the paper's backward difference, were ``target`` = l_d(t_k) the next sample."""
        rate = np.empty(self.m)
        backward_difference(target, self.samples.reshape(-1), step_counters(self.state)[1], self.dt, rate)
        return rate

    def step(self, controller: "MultistepController", target) -> np.ndarray:
        """One step of the formula with the controller's increment; returns q(t_{k+1})."""
        target = self._target(controller, target)
        if not np.all(np.isfinite(target)):
            raise DivergenceError(controller.step_index, controller.time, f"desired point is not {self.m} finite numbers")
        measured = self.hist[0].copy()
        disturbance = controller.disturbance
        if disturbance is not None and disturbance.joint_noise_std != 0:
            measured[: self.n] = disturbance.measure(measured[: self.n])
        with np.errstate(all="ignore"):
            increment = self.increment(measured, controller.time, target, self.target_rate(target))
        return self._finish(controller, self._commit_increment(controller, target, increment), target)
