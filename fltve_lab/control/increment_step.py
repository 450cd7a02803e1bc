"""The step state of a multistep controller whose increment is not compiled (QP-based IK on pink).

FLTVE (18) and the conventional step (19) run in the compiled kernels
(:class:`fltve_lab.control.step_engine.StepEngine`). A controller whose increment ι ż_k comes from a
library (pink's QP, :mod:`fltve_lab.control.qp_ik`) owns an :class:`IncrementEngine` instead: the same
interface (history, priming, the divergence checks and messages), with the increment a callable.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from fltve_lab.errors import DivergenceError
from fltve_lab.control.step_engine import EXPLOSION_LIMIT, MAX_STEP_CHANGE, divergence_reason
from fltve_lab.formulas import EULER, Formula
from fltve_lab.model.kinematics import Kinematics
from fltve_lab.model.paths import BackwardDifference

if TYPE_CHECKING:  # pragma: no cover - annotations only: the controllers import this module
    from fltve_lab.control.controllers import MultistepController

__all__ = ["IncrementEngine"]

Increment = Callable[[np.ndarray, float, np.ndarray, np.ndarray], np.ndarray]
"""increment(z_k as measured, t_k, l_d(t_k), l̇_d(t_k)) → ι ż_k."""


class IncrementEngine:
    """History z_k, z_{k−1}, …, the online l̇_d and the multistep update around a Python increment.

    Args:
        kinematics: The arm (only its sizes are used here).
        formula: The multistep formula.
        startup: "rest" or "euler".
        dt: Sampling gap ι in seconds (for the backward difference).
        increment: The controller's ι ż_k (see :data:`Increment`).
    """

    planar = False  # never a compiled whole-run loop

    def __init__(self, kinematics: Kinematics, formula: Formula, startup: str, dt: float, increment: Increment):
        self.n = int(kinematics.n_joints)
        self.m = int(kinematics.task_dim)
        self.formula = formula
        self.startup = startup
        self.increment = increment
        self.derivative = BackwardDifference(dt)
        self.hist = np.zeros((formula.steps, 0))

    def reset(self, initial_state: np.ndarray) -> None:
        """Back to t₀: every history row z(t₀) ("rest"), no path samples."""
        self.hist = np.tile(np.asarray(initial_state, dtype=float), (self.formula.steps, 1))
        self.derivative.reset()

    def prime_states(self, past_states: np.ndarray) -> None:
        """z(t₋₁), z(t₋₂), … (newest first) as the history rows after z(t₀)."""
        self.hist[1:] = past_states

    def prime_samples(self, past_targets: np.ndarray) -> None:
        """l_d(t₋₁), … (newest first) as the path history of the backward difference."""
        self.derivative.reset()
        for row in past_targets[::-1]:
            self.derivative.push(row)

    def step(self, controller: "MultistepController", target) -> np.ndarray:
        """One step of the formula with the controller's increment; returns q(t_{k+1})."""
        t = controller.time
        target = np.asarray(target, dtype=float)
        if target.shape != (self.m,) or not np.all(np.isfinite(target)):
            raise DivergenceError(controller.step_index, t, f"desired point is not {self.m} finite numbers")
        state = self.hist[0]
        disturbance = controller.disturbance
        measured = state
        if disturbance is not None and disturbance.joint_noise_std != 0:
            measured = state.copy()
            measured[: self.n] = disturbance.measure(state[: self.n])
        with np.errstate(all="ignore"):
            rate = self.derivative.estimate(target)
            increment = self.increment(measured, t, target, rate)
            formula = self.formula
            if self.startup == "euler" and controller.step_index < formula.steps - 1:
                formula = EULER
            new_state = formula.b * increment
            for a, past in zip(formula.a, self.hist):
                new_state += a * past
        kind = None
        if not np.all(np.isfinite(new_state)):
            kind = "nonfinite"
        elif np.max(np.abs(new_state)) > EXPLOSION_LIMIT:
            kind = "exploded"
        elif np.max(np.abs(new_state - state)) > MAX_STEP_CHANGE:
            kind = "jumped"
        if kind is not None:
            raise DivergenceError(controller.step_index, t, divergence_reason(controller, kind, target))
        self.derivative.push(target)
        self.hist = np.vstack([new_state[None, :], self.hist[:-1]])
        return new_state[: self.n].copy()
