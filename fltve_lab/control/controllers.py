"""The FLTVE controller (algorithm 18) and the conventional ZND controller (algorithm 19).

Both are online multistep controllers: at step k they read the desired point l_d(t_k) (never
the future), estimate l̇_d(t_k) by the paper's backward difference, and return the next joints.

FLTVE, with z = [q; γ; θ] and h = λι, ν̃ = ιν:

    z_{k+1} = −7/100 z_k + 33/50 z_{k−1} + 67/100 z_{k−2} − 13/50 z_{k−3} + 111/50 W⁺(z_k) ν̃_k   (18)

    ν̃ = [ ι l̇_d − h (f(q) − l_d) ;
          ι q̇⁺ − h (q − q⁺ + γ∘γ) ;
         −ι q̇⁻ − h (θ∘θ − q + q⁻) ;
          ι (d − B q) ]

Conventional, tracking only:

    q_{k+1} = 9/4 J⁺(q_k)(ι l̇_d − h (f(q_k) − l_d)) − 1/8 q_k + 3/4 q_{k−1} + 5/8 q_{k−2} − 1/4 q_{k−3}   (19)

Repeatable variant (beyond the paper): with a home gain c > 0 (1/s) FLTVE takes, among
the solutions of W ż = ν, the one nearest to the pull ż_b = [−c (q − q(t₀)); 0; 0] toward the start
posture, ż = ż_b + W⁺(ν − W ż_b) (:func:`fltve_lab.model.solvers.nearest_solution`). In (18) the
increment is ι ż = ι ż_b + W⁺(ν̃ − W ι ż_b): the pull is scaled by ι like ν. c = 0 is exactly the
paper's minimum-norm step. Minimum-norm redundancy resolution is not repeatable (a closed path in
task space need not close in joint space); the pull makes the self-motion converge to a periodic one.

Start-up (unstated in the paper): by default the arm is taken to be at rest before t₀, so the
missing samples z(t₋₁), z(t₋₂), z(t₋₃) repeat z(t₀) ("rest"). The alternative "euler" builds the
history with Euler steps z_{k+1} = z_k + ι ż_k until the formula has all its samples. Tests show
the steady-state results do not depend on the choice: the parasitic roots (|ς| ≈ 0.91) forget it.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from fltve_lab.model.disturbances import Disturbance
from fltve_lab.errors import ConfigurationError, DivergenceError, check_choice
from fltve_lab.control.step_engine import ConventionalEngine, FltveEngine, StepEngine
from fltve_lab.formulas import CONVENTIONAL, PAPER, Formula, get_formula
from fltve_lab.model.kinematics import Kinematics, NonFiniteKinematics, checked_kinematics
from fltve_lab.model.limits import JointLimits
from fltve_lab.model.tasks import LinearTask

__all__ = [
    "check_home_gain",
    "MultistepController",
    "FltveController",
    "ConventionalController",
    "STARTUPS",
    "SOLVERS",
    "QP_BACKENDS",
]

STARTUPS = ("rest", "euler")
SOLVERS = ("structured", "pinv")
QP_BACKENDS = ("daqp", "proxqp")
"""QP IK's backends (qpsolvers names; both are core dependencies): here, so that a setting is
checked without importing pink (:mod:`fltve_lab.control.qp_ik`)."""


def _joint_vector(q0: np.ndarray, n: int) -> np.ndarray:
    """q(t₀) as a float array of the robot's n joints, or a ConfigurationError."""
    q0 = np.asarray(q0, dtype=float)
    if q0.shape != (n,):
        raise ConfigurationError(f"q0 must have {n} joint angles for this robot, got {q0.size}")
    return q0


def _check_positive(name: str, value: float) -> float:
    value = float(value)
    if not np.isfinite(value) or value <= 0:
        raise ConfigurationError(f"{name} must be a positive finite number, got {value}")
    return value


class MultistepController:
    """Shared machinery: the clock, the validated settings and the compiled step they own.

    The step is :mod:`fltve_lab.numerics` for the lab, ``run``, ``sweep`` and ``reproduce`` alike
    (:mod:`fltve_lab.model.literal` restates it as printed, the tests' reference); its state is the
    controller's :class:`~fltve_lab.control.step_engine.StepEngine`, handed the settings every step.

    Args:
        kinematics: f(q) and J(q) of the arm.
        initial_state: z(t₀).
        dt: Sampling gap ι in seconds.
        gain: h = λι (dimensionless).
        formula: The discretisation formula (name or :class:`Formula`).
        startup: How the missing past samples are supplied: "rest" or "euler".
        disturbance: Measurement noise and disturbances on ν, or None.
    """

    def __init__(
        self,
        kinematics: Kinematics,
        initial_state: np.ndarray,
        *,
        dt: float,
        gain: float,
        formula: Formula | str,
        startup: Literal["rest", "euler"] = "rest",
        disturbance: Disturbance | None = None,
    ):
        self.startup = check_choice("start-up", startup, STARTUPS)
        self.kinematics = kinematics
        self.dt = _check_positive("sampling gap ι (dt)", dt)
        self.gain = gain
        self.formula = get_formula(formula)
        self.disturbance = disturbance
        self._initial_state = np.array(initial_state, dtype=float)
        if not np.all(np.isfinite(self._initial_state)):
            raise ConfigurationError("initial state must be finite")
        self.engine: StepEngine = self._new_engine()
        self.reset()

    def _new_engine(self) -> StepEngine:
        raise NotImplementedError

    @property
    def gain(self) -> float:
        """h = λι; may be changed between steps (takes effect at the next step)."""
        return self._gain

    @gain.setter
    def gain(self, value: float) -> None:
        self._gain = _check_positive("gain h", value)

    @property
    def lam(self) -> float:
        """λ = h/ι in 1/s."""
        return self._gain / self.dt

    def reset(self) -> None:
        """Back to t₀ with z(t₀) and an empty path history."""
        self.step_index = 0
        if self.disturbance is not None:
            self.disturbance.reset()
        self.engine.reset(self._initial_state)

    def prime(self, past_states: np.ndarray | None = None, past_targets: np.ndarray | None = None) -> None:
        """Start from a given history instead of the start-up rule (at t₀ only, before any step).

        The start-up study's use: e.g. the continuous solution (10) before t₀
        (:func:`fltve_lab.run.reference.continuous_history`); with all three past targets the
        backward difference is the paper's four-point formula from the first step.

        Args:
            past_states: z(t₋₁), z(t₋₂), …, shape (p − 1, width), newest first; None keeps the
                repeated z(t₀).
            past_targets: l_d(t₋₁), l_d(t₋₂), l_d(t₋₃), shape (≤ 3, m), newest first; None keeps
                the lower-order start of the derivative.

        Raises:
            ConfigurationError: After the first step, with the "euler" start-up, or wrong shapes.
        """
        if self.step_index != 0:
            raise ConfigurationError("a history can only be given at t₀, before the first step (reset first)")
        if self.startup != "rest":
            raise ConfigurationError("a given history replaces the 'rest' start-up; it cannot be combined with 'euler'")
        width = self._initial_state.size
        if past_states is not None:
            past_states = np.asarray(past_states, dtype=float)
            if past_states.shape != (self.formula.steps - 1, width) or not np.all(np.isfinite(past_states)):
                raise ConfigurationError(
                    f"past states must be {self.formula.steps - 1} finite rows of {width}, got shape {past_states.shape}"
                )
            self.engine.prime_states(past_states)
        if past_targets is not None:
            past_targets = np.asarray(past_targets, dtype=float)
            m = self.kinematics.task_dim
            if past_targets.ndim != 2 or past_targets.shape[1] != m or not 1 <= past_targets.shape[0] <= 3:
                raise ConfigurationError(f"past targets must be 1 to 3 rows of {m}, got shape {past_targets.shape}")
            self.engine.prime_samples(past_targets)

    @property
    def time(self) -> float:
        """t_k = k ι in seconds, the time of the current state."""
        return self.step_index * self.dt

    @property
    def state(self) -> np.ndarray:
        """z(t_k) (a copy)."""
        return self.engine.hist[0].copy()

    @property
    def q(self) -> np.ndarray:
        """Joint angles q(t_k) in radians (a copy)."""
        return self.engine.hist[0, : self.kinematics.n_joints].copy()

    def step(self, target: np.ndarray) -> np.ndarray:
        """Advance one sampling gap towards l_d(t_k) = ``target``; returns q(t_{k+1}).

        Raises:
            DivergenceError: A non-finite f(q) or J(q), a singular factorisation, a non-finite
                desired point, or a new state that is non-finite, exploding or jumping (the
                evidence in the message). The last good state is kept; :meth:`reset` recovers.
                Anything else (a bug) propagates as it is.
        """
        try:
            q_next = self.engine.step(self, target)
        except NonFiniteKinematics as error:
            raise DivergenceError(self.step_index, self.time, str(error)) from error
        except np.linalg.LinAlgError as error:
            raise DivergenceError(self.step_index, self.time, f"linear algebra failed: {error}") from error
        self.step_index += 1
        return q_next


def check_home_gain(value: float) -> float:
    """c in 1/s as a float, or a ConfigurationError naming the valid range (finite, ≥ 0)."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"home gain c must be a number in 1/s (0 = the paper's step), got {value!r}") from None
    if not np.isfinite(value) or value < 0:
        raise ConfigurationError(f"home gain c must be a finite number >= 0 in 1/s (0 = the paper's step), got {value}")
    return value


class FltveController(MultistepController):
    """The paper's FLTVE controller, algorithm (18), with z = [q; γ; θ].

    Args:
        kinematics, dt, gain, startup, disturbance: As for :class:`MultistepController`.
        q0: q(t₀) in radians, shape (n,).
        limits: Joint bands q⁻(t), q⁺(t) (layers 2, 3).
        task: Layer-4 linear task A q̇ + B q = d, or None to switch it off.
        slack0: γ(t₀) = θ(t₀), scalar or shape (n,) (the paper uses 1).
        formula: Discretisation formula; the paper's by default.
        solver: "structured" (the compiled Schur-complement solve, exact where W has full rank)
            or "pinv" (each increment by the literal SVD pseudo-inverse of (9), the reference;
            ν̃ and the multistep update are the same compiled code).
        home_gain: c in 1/s of the pull toward q(t₀) (see the module docstring); 0 is the paper.
        home: The posture the pull goes toward, radians, shape (n,); None: q(t₀).
    """

    def __init__(
        self,
        kinematics: Kinematics,
        q0: np.ndarray,
        *,
        dt: float,
        gain: float,
        limits: JointLimits,
        task: LinearTask | None = None,
        slack0: float | np.ndarray = 1.0,
        formula: Formula | str = PAPER,
        solver: Literal["structured", "pinv"] = "structured",
        startup: Literal["rest", "euler"] = "rest",
        disturbance: Disturbance | None = None,
        home_gain: float = 0.0,
        home: np.ndarray | None = None,
    ):
        n = kinematics.n_joints
        q0 = _joint_vector(q0, n)
        self._home = q0.copy() if home is None else _joint_vector(home, n).copy()
        self.home_gain = home_gain
        self.solver = check_choice("solver", solver, SOLVERS)
        self.limits = limits
        self.task = task
        slack = np.broadcast_to(np.asarray(slack0, dtype=float), (n,))
        if np.any(slack == 0):
            # γ̇ = 2γ y and θ̇ = 2θ y (the slack columns of W⁺ scale with γ, θ): a slack at exactly
            # zero never moves again and pins its joint, so it cannot be a starting value.
            raise ConfigurationError(
                "slack0 (γ(t₀) = θ(t₀)) must be nonzero: a slack at exactly 0 is a fixed point of "
                "the slack dynamics and would pin its joint; the paper uses 1"
            )
        super().__init__(
            kinematics,
            np.concatenate([q0, slack, slack]),
            dt=dt,
            gain=gain,
            formula=formula,
            startup=startup,
            disturbance=disturbance,
        )

    @property
    def home_gain(self) -> float:
        """c in 1/s of the pull toward q(t₀); may be changed between steps (0: the paper's step)."""
        return self._home_gain

    @home_gain.setter
    def home_gain(self, value: float) -> None:
        self._home_gain = check_home_gain(value)

    @property
    def home(self) -> np.ndarray:
        """The posture the home gain pulls toward (q(t₀) unless given), radians (a copy)."""
        return self._home.copy()

    @property
    def slack_upper(self) -> np.ndarray:
        """γ(t_k), the upper-limit slack: q⁺ − q = γ∘γ at the ZND equilibrium."""
        n = self.kinematics.n_joints
        return self.engine.hist[0, n : 2 * n].copy()

    @property
    def slack_lower(self) -> np.ndarray:
        """θ(t_k), the lower-limit slack: q − q⁻ = θ∘θ at the ZND equilibrium."""
        n = self.kinematics.n_joints
        return self.engine.hist[0, 2 * n :].copy()

    def linear_system(
        self, state: np.ndarray, t: float, target: np.ndarray, target_rate: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The pieces of W(z) and ν̃ = ιν at z = ``state``, t = t_k, as printed in (9).

        The compiled step computes the same ν̃ in its kernel; this numpy form is for the
        references (:mod:`fltve_lab.model.literal`, (10) in :mod:`fltve_lab.run.reference`) and users.

        Returns:
            (C, γ, θ, ν̃) with C = [J(q); A(t)] and ν̃ in the row order of
            :func:`fltve_lab.model.solvers.assemble_w`.
        """
        n = self.kinematics.n_joints
        q, gamma, theta = state[:n], state[n : 2 * n], state[2 * n :]
        h, dt = self.gain, self.dt
        position, jacobian = checked_kinematics(self.kinematics, q)
        lower, upper = self.limits.bounds(t)
        lower_rate, upper_rate = self.limits.rates(t)
        rows = [jacobian]
        parts = [dt * target_rate - h * (position - target)]
        if self.task is not None:
            a, b, d = self.task.matrices(t, n)
            rows.append(a)
            parts.append(dt * (d - b @ q))
        parts.append(dt * upper_rate - h * (q - upper + gamma * gamma))
        parts.append(-dt * lower_rate - h * (theta * theta - q + lower))
        return np.vstack(rows), gamma, theta, np.concatenate(parts)

    def _new_engine(self) -> FltveEngine:
        return FltveEngine(self.kinematics, self.formula, self.startup)


class ConventionalController(MultistepController):
    """The conventional ZND controller, algorithm (19): tracking only, state q.

    Args:
        kinematics, dt, gain, startup, disturbance: As for :class:`MultistepController`.
        q0: q(t₀) in radians, shape (n,).
        formula: Discretisation formula; (19)'s own by default.
    """

    def __init__(
        self,
        kinematics: Kinematics,
        q0: np.ndarray,
        *,
        dt: float,
        gain: float,
        formula: Formula | str = CONVENTIONAL,
        startup: Literal["rest", "euler"] = "rest",
        disturbance: Disturbance | None = None,
    ):
        q0 = _joint_vector(q0, kinematics.n_joints)
        super().__init__(
            kinematics, q0, dt=dt, gain=gain, formula=formula, startup=startup, disturbance=disturbance
        )

    def _new_engine(self) -> ConventionalEngine:
        return ConventionalEngine(self.kinematics, self.formula, self.startup)
