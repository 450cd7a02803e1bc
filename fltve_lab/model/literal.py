"""The steps (18) and (19) as printed, with the literal pseudo-inverse: the reference of the tests.

The controllers step through the compiled kernels (:mod:`fltve_lab.numerics`), the one
implementation. This module restates each step in the paper's own terms, with no structure
exploited and no speed sought, so that the tests can hold the kernels against it:

    FLTVE (18):        z_{k+1} = Σ_i a_i z_{k−i} + b W⁺(z_k) ν̃_k      (W, ν̃ of (9), ι ν = ν̃)
    conventional (19): q_{k+1} = Σ_i a_i q_{k−i} + b J⁺(q_k) (ι l̇_d,k − h (f(q_k) − l_d,k))

with W⁺ the SVD pseudo-inverse (:func:`~fltve_lab.model.solvers.nearest_solution` with ``solver="pinv"``,
which with a home gain c is ι ż = ι ż_b + W⁺(ν̃ − W ι ż_b)), l̇_d,k the paper's backward difference
(:class:`fltve_lab.model.paths.BackwardDifference`) and the same start-up rules. A :class:`LiteralStep`
reads the settings of the controller it mirrors (gain, band, task, home gain, disturbance), none of its state.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fltve_lab.formulas import EULER
from fltve_lab.model.kinematics import checked_kinematics
from fltve_lab.model.paths import BackwardDifference
from fltve_lab.model.solvers import home_pull, nearest_solution

if TYPE_CHECKING:  # the controllers (a layer above) are read, never imported
    from fltve_lab.control.controllers import MultistepController

__all__ = ["LiteralStep"]


class LiteralStep:
    """The literal step of the controller ``like``, from its z(t₀), with its own history.

    Args:
        like: The controller whose settings are mirrored (read at every step, so a gain or a
            home gain changed on it between steps is followed). Its disturbance, if any, must be
            a separate instance with the same seed, given as ``disturbance``.
        disturbance: The noise source of this reference (drawn in the controller's order: q̂, w).
    """

    def __init__(self, like: MultistepController, disturbance=None):
        self.like = like
        self.disturbance = disturbance
        self.history = [like.state for _ in range(like.formula.steps)]
        self.derivative = BackwardDifference(like.dt)
        self.step_index = 0

    @property
    def state(self) -> np.ndarray:
        """z(t_k) of the reference (a copy)."""
        return self.history[0].copy()

    def increment(self, state: np.ndarray, target: np.ndarray, target_rate: np.ndarray) -> np.ndarray:
        """ι ż_k by the literal pseudo-inverse (W⁺ν̃ for (18), J⁺ρ for (19))."""
        like, t, n = self.like, self.step_index * self.like.dt, self.like.kinematics.n_joints
        disturbance = self.disturbance
        if disturbance is not None and disturbance.joint_noise_std != 0:
            state = state.copy()
            state[:n] = disturbance.measure(state[:n])
        if hasattr(like, "linear_system"):  # FLTVE (18): W and ν̃ of (9); the conventional (19) has none
            rows, gamma, theta, nu = like.linear_system(state, t, target, target_rate)
            if disturbance is not None:
                nu = nu + like.dt * disturbance.on_nu(t, nu.size)
            pull = home_pull(state[:n], like.home, like.home_gain * like.dt) if like.home_gain != 0 else None
            return nearest_solution(rows, gamma, theta, nu, pull, solver="pinv")
        position, jacobian = checked_kinematics(like.kinematics, state)
        rho = like.dt * target_rate - like.gain * (position - target)
        if disturbance is not None:
            rho = rho + like.dt * disturbance.on_nu(t, rho.size)
        return np.linalg.pinv(jacobian) @ rho

    def step(self, target: np.ndarray) -> np.ndarray:
        """z(t_{k+1}) of the printed formula (returns the whole state)."""
        target = np.asarray(target, dtype=float)
        rate = self.derivative.estimate(target)
        formula = self.like.formula
        if self.like.startup == "euler" and self.step_index < formula.steps - 1:
            formula = EULER
        new = formula.b * self.increment(self.history[0], target, rate)
        for a, past in zip(formula.a, self.history):
            new = new + a * past
        self.derivative.push(target)
        self.history.insert(0, new)
        del self.history[self.like.formula.steps :]
        self.step_index += 1
        return new.copy()
