"""QP-based differential inverse kinematics on pink: the method engineers use instead of FLTVE.

Each step solves one small QP with pink (on pinocchio and ``qpsolvers``) over the joint
displacement Δq = ι q̇ and moves q_{k+1} = q_k + Δq:

    minimise   ½ ‖J Δq − r‖²_W + ½ μ ‖Δq‖²                          (tracking as a cost)
    subject to q⁻(t_k) + ι q̇⁻(t_k) ≤ q_k + Δq ≤ q⁺(t_k) + ι q̇⁺(t_k)      (the band, hard)
               A (q_k + Δq − q(t₀)) = 0                                  (layer 4, hard)

with r = ι l̇_d,k − h (f(q_k) − l_d,k), h = λι, the tracking row of the FLTVE's ν̃ (l̇_d,k the
paper's online backward difference), W = cost·I on the tracked axes and μ pink's Tikhonov damping.

In pink's terms (tasks are costs ½‖J Δq + α e‖²_W, constraints are J Δq = −α e):

* :class:`FramePositionTask`: e(q) = f(q) − p*, α = h, p* = l_d,k + (ι/h) l̇_d,k, so −α e = r.
  Pink's own ``FrameTask`` regulates the SE(3) log in the *frame's* axes, which couples position
  with orientation through Jlog6 and cannot leave out a world axis (the planar arm's inert z).
* :class:`BandLimit`: the band on q + ι q̇, predicted one gap ahead from q±(t_k) and q̇±(t_k),
  the information the FLTVE's layers 2-3 use, so the controller reads no future either.
* Layer 4 (A q̇ = 0 tasks) is pink's ``LinearHolonomicTask`` A (q ⊖ q(t₀)) = 0, a hard equality
  (``task_as="constraint"``) or a cost (``task_as="cost"``). With B ≠ 0 or d ≠ 0 (a custom task)
  the velocity form A Δq = ι (d − B q) is used (the task re-anchored at q_k every step).

The controller is Euler forward (z_{k+1} = z_k + ι ż_k) on the package's multistep machinery
(clock, online derivative, divergence checks): its truncation error per step is O(ι²), so at
fixed h the steady tracking error should scale as O(ι²), against O(ι⁴) for (18).

Failures raise :class:`fltve_lab.errors.QpFailure` carrying the ``qpsolvers.Problem`` and the
backend's solution, so the CLI reports it and the lab pauses that controller.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import pinocchio as pin
import qpsolvers
from pink import Configuration, build_ik, solve_ik
from pink.exceptions import NoSolutionFound
from pink.limits import Limit
from pink.tasks import LinearHolonomicTask, Task

from fltve_lab.control.controllers import QP_BACKENDS, MultistepController, _check_positive, _joint_vector
from fltve_lab.control.step_engine import IncrementEngine
from fltve_lab.model.disturbances import Disturbance
from fltve_lab.errors import ConfigurationError, QpFailure, check_choice
from fltve_lab.formulas import EULER
from fltve_lab.model.kinematics import Kinematics, PlanarArm, UrdfKinematics, planar_urdf
from fltve_lab.model.limits import JointLimits
from fltve_lab.model.tasks import LinearTask

__all__ = [
    "QP_BACKENDS",
    "DEFAULT_QP_BACKEND",
    "DEFAULT_DAMPING",
    "BACKEND_TOLERANCES",
    "TASK_MODES",
    "FramePositionTask",
    "BandLimit",
    "QpIkController",
    "pinocchio_kinematics",
]

_INSTALL_HINTS = {"daqp": "pip install daqp", "proxqp": "pip install proxsuite"}

DEFAULT_QP_BACKEND = "daqp"
"""The default backend. Measured on the paper's experiment (ι = 0.01 s, posture on, μ = 1e-4):
daqp (dual active set, exact linear algebra) solves a step's QP in ~26 µs and meets the band to
round-off (G Δq − h ≤ 1e-16); proxqp (proximal augmented Lagrangian) takes ~130 µs at the
tolerance needed to agree with daqp to 1e-10 rad per step. ``benchmarks/bench_step.py`` prints
both."""

DEFAULT_DAMPING = 1e-4
"""μ, pink's Tikhonov damping on Δq ([cost]²/rad²).

A redundant arm (n > m) makes JᵀWJ singular: μ > 0 picks the damped least-squares self-motion
(μ → 0 gives J⁺ r, the conventional choice) and bounds cond(H) by ~σ²_max/μ. A first-order
backend's Δq is only accurate to ~tol/μ: 1e-4 lets proxqp agree with daqp to 1e-10 per step,
while the tracking bias (μ/σ²(J) relative) moves the paper's steady error by < 2 %, far below the
O(ι²) discretisation error at every ι of the paper."""

BACKEND_TOLERANCES: dict[str, dict[str, float]] = {
    "daqp": {"primal_tol": 1e-12, "dual_tol": 1e-12},
    "proxqp": {"eps_abs": 1e-14, "eps_rel": 0.0},
}
"""Stopping tolerances passed to each backend (their defaults, 1e-6 and 1e-3, let a joint cross
its band by that much); ``solver_options`` overrides them."""

TASK_MODES: tuple[str, ...] = ("constraint", "cost")

SINGULAR_RATIO = 1e-12
"""A QP whose cost curvature in some direction is below this fraction of its largest is singular."""


def pinocchio_kinematics(kinematics: Kinematics) -> UrdfKinematics:
    """The pinocchio model pink needs: a :class:`UrdfKinematics` as is, or for a :class:`PlanarArm`
    with equal links the model of :func:`~fltve_lab.model.kinematics.planar_urdf` (same f, J).

    Raises:
        ConfigurationError: A planar arm with unequal links (no URDF is generated for it) or
            kinematics of another kind.
    """
    if isinstance(kinematics, UrdfKinematics):
        return kinematics
    if isinstance(kinematics, PlanarArm):
        lengths = kinematics.link_lengths
        if not np.all(lengths == lengths[0]):
            raise ConfigurationError("QP IK needs a pinocchio model; planar arms with unequal links have none")
        return UrdfKinematics(planar_urdf(kinematics.n_joints, float(lengths[0])), "ee", "xy")
    raise ConfigurationError(
        f"QP IK needs pinocchio kinematics (UrdfKinematics or PlanarArm), got {type(kinematics).__name__}"
    )


class FramePositionTask(Task):
    """Position of a frame on chosen world axes: e(q) = f(q) − p*, J(q) = ∂f/∂q.

    J(q) is the matching rows of pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian, read from the
    data pink's :class:`~pink.Configuration` keeps up to date; pink makes it ½‖J Δq + α e‖²_W.

    Args:
        frame_id, rows: The end effector's pinocchio frame index and the tracked axes' indices into (x, y, z).
        cost: W's diagonal, [cost]/m.
        gain: α, pink's task gain (here h).
    """

    def __init__(self, frame_id: int, rows: Sequence[int], cost: float = 1.0, gain: float = 1.0):
        super().__init__(cost=float(cost), gain=gain, lm_damping=0.0)
        self.frame_id = int(frame_id)
        self.rows = np.asarray(rows, dtype=int)
        self.target: np.ndarray | None = None

    def set_target(self, position: np.ndarray) -> None:
        """p*, the target position on the tracked axes, metres."""
        self.target = np.array(position, dtype=float)

    def compute_error(self, configuration: Configuration) -> np.ndarray:
        if self.target is None:
            raise ConfigurationError("FramePositionTask: no target set")
        return configuration.data.oMf[self.frame_id].translation[self.rows] - self.target

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        jacobian = pin.getFrameJacobian(
            configuration.model, configuration.data, self.frame_id, pin.LOCAL_WORLD_ALIGNED
        )
        return np.reshape(jacobian, (6, -1))[self.rows]

    def __repr__(self) -> str:
        return f"FramePositionTask(frame_id={self.frame_id}, rows={self.rows.tolist()}, cost={self.cost}, gain={self.gain})"


class BandLimit(Limit):
    """The band as pink limits on the next configuration: q⁻_next ≤ q_k + Δq ≤ q⁺_next.

    q±_next = q±(t_k) + ι q̇±(t_k); as G Δq ≤ h: G = [I; −I], h = [q⁺_next − q_k; q_k − q⁻_next].
    A joint already outside the band gets a negative bound: the QP must bring it back in one step.
    """

    def __init__(self, limits: JointLimits):
        self.limits = limits
        self.q = np.zeros(0)
        self.lower_next = np.zeros(0)
        self.upper_next = np.zeros(0)

    def update(self, t: float, q: np.ndarray, dt: float) -> None:
        """Set the current joints q_k (radians) and predict the band at t_k + ι."""
        lower, upper = self.limits.bounds(t)
        lower_rate, upper_rate = self.limits.rates(t)
        self.q = np.asarray(q, dtype=float)
        self.lower_next = np.asarray(lower) + dt * np.asarray(lower_rate)
        self.upper_next = np.asarray(upper) + dt * np.asarray(upper_rate)

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> tuple[np.ndarray, np.ndarray]:
        eye = np.eye(self.q.size)
        return np.vstack([eye, -eye]), np.concatenate([self.upper_next - self.q, self.q - self.lower_next])


def _weighted_jacobian(task: Task, configuration: Configuration) -> np.ndarray:
    """W J of a pink task, W = diag(cost) as in pink's ``Task.compute_qp_objective``."""
    jacobian = task.compute_jacobian(configuration)
    cost = 1.0 if task.cost is None else task.cost
    if np.isscalar(cost):
        return float(cost) * jacobian
    return np.asarray(cost, dtype=float)[:, None] * jacobian


class QpIkController(MultistepController):
    """QP-based differential IK on pink (see the module docstring), state q.

    Args:
        kinematics: A :class:`PlanarArm` or :class:`UrdfKinematics` (see :func:`pinocchio_kinematics`).
        q0: q(t₀) in radians, shape (n,).
        dt: Sampling gap ι in seconds.
        gain: h = λι, the tracking task's gain α.
        limits: The joint band (hard inequality on q + ι q̇).
        task: Layer-4 task A q̇ + B q = d, or None.
        task_as: "constraint" (hard equality) or "cost" (weight ``task_cost``).
        qp_backend: A qpsolvers backend of :data:`QP_BACKENDS`.
        damping: μ ≥ 0, pink's Tikhonov damping on Δq.
        tracking_cost: W's diagonal on the tracked axes, [cost]/m.
        task_cost: Weight of layer 4 when ``task_as="cost"``, [cost]/rad.
        disturbance: Measurement noise and disturbances on the tracking rhs r, or None.
        solver_options: Extra keyword arguments for the backend; they override
            :data:`BACKEND_TOLERANCES`.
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
        task_as: Literal["constraint", "cost"] = "constraint",
        qp_backend: str = DEFAULT_QP_BACKEND,
        damping: float = DEFAULT_DAMPING,
        tracking_cost: float = 1.0,
        task_cost: float = 1e3,
        disturbance: Disturbance | None = None,
        solver_options: dict | None = None,
    ):
        q0 = _joint_vector(q0, kinematics.n_joints)
        check_choice("task mode", task_as, TASK_MODES)
        self.damping = float(damping)
        if not (np.isfinite(self.damping) and self.damping >= 0):
            raise ConfigurationError(f"QP damping μ must be a finite number >= 0, got {self.damping}")
        self.qp_backend = check_choice("QP backend", qp_backend, QP_BACKENDS)
        if qp_backend not in qpsolvers.available_solvers:
            raise ConfigurationError(f"QP backend {qp_backend!r} is not installed; {_INSTALL_HINTS[qp_backend]}")
        self.task_as = task_as
        self.solver_options = {**BACKEND_TOLERANCES[qp_backend], **(solver_options or {})}
        self.model_kinematics = pinocchio_kinematics(kinematics)  # the same joints and tracked axes
        model = self.model_kinematics.model.copy()
        # The band is the controller's limit (as for the FLTVE); the URDF's own limits would make
        # pink's check_limits stop the run, so this model has none.
        model.lowerPositionLimit[:] = -np.inf
        model.upperPositionLimit[:] = np.inf
        self._model = model
        self._data = model.createData()
        cost = _check_positive("tracking cost", tracking_cost)
        self.tracking = FramePositionTask(self.model_kinematics.frame_id, self.model_kinematics.rows, cost=cost, gain=gain)
        self.band = BandLimit(limits)
        self.limits = limits
        self._task_cost = _check_positive("task cost", task_cost)
        self._q0_config = self.model_kinematics.configuration(q0).copy()
        self._anchor = self._q0_config
        self.task = task
        super().__init__(kinematics, q0, dt=dt, gain=gain, formula=EULER, startup="rest", disturbance=disturbance)

    @property
    def task(self) -> LinearTask | None:
        """Layer 4; may be changed between steps: it holds A (q − q_k) = 0 from the q_k at which it
        is set (at t₀: q(t₀)), as the FLTVE's A q̇ = 0 does from that step on."""
        return self._task

    @task.setter
    def task(self, task: LinearTask | None) -> None:
        n = self.model_kinematics.n_joints
        self._task = task
        self._holonomic = None
        if task is None:
            return
        if hasattr(self, "engine"):  # a live change: anchor at the current joints
            self._anchor = self.model_kinematics.configuration(self.q).copy()
        a, b, d = task.matrices(0.0, n)
        self._task_is_holonomic = not np.any(b) and not np.any(d)
        self._holonomic = LinearHolonomicTask(
            np.array(a, dtype=float), np.zeros(a.shape[0]), self._anchor.copy(),
            cost=self._task_cost if self.task_as == "cost" else None, gain=1.0,
        )

    def reset(self) -> None:
        """Back to t₀; a task set live is anchored at q(t₀) again."""
        super().reset()
        self._anchor = self._q0_config
        if self._holonomic is not None:
            self._holonomic.q_0 = self._q0_config.copy()

    def configuration(self, q: np.ndarray) -> Configuration:
        """Pink's configuration at joints q (forward kinematics and Jacobians computed)."""
        config = self.model_kinematics.configuration(q).copy()
        return Configuration(self._model, self._data, config, copy_data=False)

    def _update_layer4(self, q: np.ndarray, t: float) -> None:
        """Layer 4 at t_k: A (q ⊖ q(t₀)) = 0, or for B ≠ 0 / d ≠ 0, A Δq = ι (d − B q_k)."""
        if self._holonomic is None:
            return
        a, b, d = self.task.matrices(t, q.size)
        self._holonomic.A = np.array(a, dtype=float)
        if self._task_is_holonomic:
            self._holonomic.q_0 = self._anchor
            self._holonomic.b = np.zeros(a.shape[0])
        else:
            # e = A (q ⊖ q_k) − b = −b, and the constraint A Δq = −α e = ι (d − B q_k) with α = 1
            self._holonomic.q_0 = self.model_kinematics.configuration(q).copy()
            self._holonomic.b = self.dt * (np.asarray(d, dtype=float) - np.asarray(b, dtype=float) @ q)

    def prepare(self, state: np.ndarray, t: float, target: np.ndarray, target_rate: np.ndarray) -> tuple[Configuration, list, list]:
        """Pink's tasks and limits for step k: (configuration, cost tasks, equality tasks).

        p* = l_d + (ι/h)(l̇_d + w) with α = h, so −α e = r (+ ι w, a disturbance on ν, if any).
        """
        q = state
        self.tracking.gain = self.gain
        if self.disturbance is not None:
            target_rate = target_rate + self.disturbance.on_nu(t, target_rate.size)
        self.tracking.set_target(target + (self.dt / self.gain) * target_rate)
        self.band.update(t, q, self.dt)
        self._update_layer4(q, t)
        tasks: list = [self.tracking]
        constraints: list = []
        if self._holonomic is not None:
            (constraints if self.task_as == "constraint" else tasks).append(self._holonomic)
        return self.configuration(q), tasks, constraints

    def next_problem(self, target: np.ndarray) -> qpsolvers.Problem:
        """The QP (pink's ``build_ik``, in Δq = ι q̇) the next :meth:`step` towards l_d(t_k) = ``target`` will solve."""
        target = np.asarray(target, dtype=float)
        configuration, tasks, constraints = self.prepare(self.state, self.time, target, self.engine.target_rate(target))
        return build_ik(configuration, tasks, self.dt, damping=self.damping, limits=[self.band], constraints=constraints or None)

    def _check_unique(self, configuration: Configuration, tasks: list, constraints: list, t: float) -> None:
        """Refuse a singular QP, flat along some Δq: σ²_min + μ ≤ :data:`SINGULAR_RATIO` (σ²_max + μ).

        P = Σ JᵢᵀWᵢ²Jᵢ + μI is positive definite on the equality constraints' null space iff the
        stacked rows [WᵢJᵢ; A] have full column rank or μ > 0.
        """
        rows = [_weighted_jacobian(task, configuration) for task in tasks]
        rows += [task.compute_jacobian(configuration) for task in constraints]
        frobenius_sq = sum(float(np.vdot(row, row)) for row in rows)
        if self.damping > SINGULAR_RATIO * (frobenius_sq + self.damping):
            return  # μ alone bounds the curvature from below (σ²_max ≤ ‖·‖²_F): no SVD needed
        stacked = np.vstack(rows)
        sigma = np.linalg.svd(stacked, compute_uv=False)
        n = stacked.shape[1]
        sigma_min_sq = sigma[-1] ** 2 if sigma.size >= n else 0.0
        if sigma_min_sq + self.damping <= SINGULAR_RATIO * (sigma[0] ** 2 + self.damping):
            raise QpFailure(
                self.step_index, t,
                f"singular QP: the step is not unique (σ_min² + μ = {sigma_min_sq + self.damping:.2g} against "
                f"σ_max² = {sigma[0] ** 2:.3g} over {n} joints, damping μ = {self.damping:g}); use a damping μ > 0",
                None, None,
            )

    def _new_engine(self) -> IncrementEngine:
        return IncrementEngine(self.kinematics, self.formula, self.startup, self.dt, self.increment)

    def increment(self, state: np.ndarray, t: float, target: np.ndarray, target_rate: np.ndarray) -> np.ndarray:
        """Δq = ι q̇ of step k: pink's QP at z_k (measured), l_d(t_k), l̇_d(t_k).

        Raises:
            QpFailure: A singular or infeasible QP, with the problem and the backend's result.
        """
        configuration, tasks, constraints = self.prepare(state, t, target, target_rate)
        self._check_unique(configuration, tasks, constraints, t)
        try:
            velocity = solve_ik(
                configuration, tasks, self.dt, solver=self.qp_backend, damping=self.damping,
                limits=[self.band], constraints=constraints or None, **self.solver_options,
            )
        except NoSolutionFound as error:
            raise QpFailure(self.step_index, t, self._failure_reason(error), error.problem, error.results) from None
        return self.dt * np.asarray(velocity, dtype=float)

    def _failure_reason(self, error: NoSolutionFound) -> str:
        """Why the QP failed, with the evidence a user can act on."""
        problem = error.problem
        margins = np.minimum(self.band.upper_next - self.band.q, self.band.q - self.band.lower_next)
        parts = [f"QP IK ({self.qp_backend}) found no solution"]
        if np.any(self.band.upper_next < self.band.lower_next):
            parts.append("the band of the next step is empty (q⁺ < q⁻)")
        elif problem.A is not None:
            parts.append(f"the layer-4 equality ({problem.A.shape[0]} row) and the band cannot both hold")
        outside = np.flatnonzero(margins < 0)
        if outside.size:
            listed = ", ".join(f"{i + 1} ({margins[i]:.3g} rad)" for i in outside[:6])
            parts.append(f"joints outside the next band: {listed}")
        sigma = np.linalg.svd(self.tracking.compute_jacobian(self.configuration(self.band.q)), compute_uv=False)
        parts.append(f"σ_min(J) = {sigma[-1]:.2g} m/rad")
        return "; ".join(parts)
