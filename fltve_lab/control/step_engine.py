"""The step of every multistep controller: its explicit state and its one call.

A :class:`StepEngine`, owned by its controller, holds the whole state of the step in one
:class:`~fltve_lab.numerics.state.StepState` (history z_k, z_{k−1}, …, the backward difference's
path samples, band and task rows, the kernels' scratch); every step is one numba call
(:mod:`fltve_lab.numerics.step`) on it, the controller's settings (h, c, band, task, disturbance)
handed over each step. The engine never writes the controller. What runs compiled, and what in Python:

* kinematics: :class:`~fltve_lab.model.kinematics.PlanarArm` is evaluated inside the kernel; any other
  :class:`~fltve_lab.model.kinematics.Kinematics` (e.g. pinocchio's ``UrdfKinematics``) is called once
  per step for f(q), J(q), and the kernel does the rest;
* limits: a :class:`~fltve_lab.model.limits.ConstantBand` (immutable: its arrays are read-only) is
  copied into the kernel's block once; any other :class:`~fltve_lab.model.limits.JointLimits` is
  evaluated every step (q⁻, q⁺, q̇⁻, q̇⁺);
* task: None and :class:`~fltve_lab.model.tasks.PostureTask` are constant and cached; any other
  :class:`~fltve_lab.model.tasks.LinearTask` is evaluated every step;
* disturbances (:class:`~fltve_lab.model.disturbances.Disturbance`): the noise is drawn in Python
  (q̂, then w), the kernel evaluates f, J and the ν̃ rows at q̂ and adds ι w to ν̃;
* the solve, where the Schur complement falls back (:mod:`fltve_lab.model.solvers`) and on every
  step with ``solver="pinv"``: the literal pinv of W (``lstsq`` for (19)); the kernel commits it.

A controller whose increment comes from a library (pink's QP, :mod:`fltve_lab.control.qp_ik`)
owns an :class:`IncrementEngine`: the same state, checks and commit around a Python increment.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import TYPE_CHECKING

import numpy as np
from numba.core import types

from fltve_lab.errors import ConfigurationError, DivergenceError, FltveError
from fltve_lab.formulas import Formula
from fltve_lab.model.kinematics import Kinematics, NonFiniteKinematics, PlanarArm, checked_kinematics
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.solvers import assemble_w, min_norm_pinv
from fltve_lab.model.tasks import PostureTask
from fltve_lab.numerics import status as S
from fltve_lab.numerics._jit import specialisation
from fltve_lab.numerics.multistep import backward_difference, commit
from fltve_lab.numerics.state import STEP_STATE_TYPE, StepState, new_step_state, set_step_counters, set_step_settings, step_counters
from fltve_lab.numerics.step import conventional_step, fltve_step

if TYPE_CHECKING:  # pragma: no cover - annotations only: the controllers import this module
    from fltve_lab.control.controllers import ConventionalController, FltveController, MultistepController

__all__ = ["StepEngine", "FltveEngine", "ConventionalEngine", "IncrementEngine", "divergence_reason"]


class StepEngine:
    """One controller's :class:`~fltve_lab.numerics.state.StepState` and the Python half of its step.

    A compiled engine names its ``kernel`` (:mod:`fltve_lab.numerics.step`), ``sync`` (the
    controller's settings into the state) and ``_fallback`` (the increment where the kernel falls back).

    Attributes:
        state: The StepState every kernel call receives (rebuilt when the task's row count j changes).
        hist: Its history as a (p, width) numpy view, row 0 = z_k.
        samples: The path samples l_d(t_{k−1}), … as a (3, m) view.
        band, task_block, c_rows, nu, inc, measured, nu_disturbance, pull: Views of the state's
            ``band`` (4, n), ``task`` (j, 2n + 1), ``constraint_rows`` (r, n), ``nu``,
            ``increment``, ``measured``, ``nu_disturbance`` and ``pull``.

    Args:
        kinematics, formula, startup: The controller's (the first p − 1 steps use Euler with "euler").
        task_rows: Rows j of the layer-4 task the state is sized for.
    """

    width_factor = 1

    def __init__(self, kinematics: Kinematics, formula: Formula, startup: str, task_rows: int = 0):
        self.n = int(kinematics.n_joints)
        self.m = int(kinematics.task_dim)
        self.kinematics = kinematics
        # Exactly PlanarArm: a subclass may override f, J (the kernel would not see it).
        self.planar = type(kinematics) is PlanarArm
        self.formula = formula
        self.euler_steps = self.formula.steps - 1 if startup == "euler" else 0
        self._build(task_rows)

    def _build(self, task_rows: int, keep: tuple[np.ndarray, np.ndarray, tuple[int, int]] | None = None) -> None:
        n, m, p = self.n, self.m, self.formula.steps
        width = self.width_factor * n
        self.j = task_rows
        self.state: StepState = new_step_state(n, m, task_rows, p, width, self.euler_steps)
        arrays = self.state.arrays()
        arrays.coefficients[:] = np.concatenate([[self.formula.b], self.formula.a])
        if self.planar:
            arrays.link_lengths[:] = self.kinematics.link_lengths
        self.hist = arrays.history.reshape(p, width)
        self.samples = arrays.samples.reshape(3, m)
        self.band = arrays.band.reshape(4, n)
        self.task_block = arrays.task.reshape(task_rows, 2 * n + 1)
        self.c_rows = arrays.constraint_rows.reshape(m + task_rows, n)
        self.nu = arrays.nu
        self.inc = arrays.increment
        self.measured = arrays.measured
        self.nu_disturbance = arrays.nu_disturbance
        self.home = arrays.home  # the home posture (q(t₀) unless given): set by FltveEngine.sync
        self.pull = arrays.pull
        self._home_set = False
        self._band_mode = 0
        self._noisy = False
        self._disturbed = False
        self._written: tuple | None = None  # (c, literal) last written with the flags; None: write again
        if keep is not None:
            hist, samples, counters = keep
            self.hist[:] = hist
            self.samples[:] = samples
            set_step_counters(self.state, *counters)

    def reset(self, initial_state: np.ndarray) -> None:
        """Back to t₀: every history row z(t₀) ("rest"), no path samples."""
        self.hist[:] = initial_state
        self.samples[:] = 0.0
        set_step_counters(self.state, 0, 0)

    def prime_states(self, past_states: np.ndarray) -> None:
        """z(t₋₁), z(t₋₂), … (newest first) as the history rows after z(t₀)."""
        self.hist[1:] = past_states

    def prime_samples(self, past_targets: np.ndarray) -> None:
        """l_d(t₋₁), … (newest first) as the path history of the backward difference."""
        self.samples[:] = 0.0
        self.samples[: past_targets.shape[0]] = past_targets
        step_count, _ = step_counters(self.state)
        set_step_counters(self.state, step_count, past_targets.shape[0])

    def _target(self, controller: "MultistepController", target, finite: bool = False) -> np.ndarray:
        """l_d(t_k) as C-contiguous float64, DivergenceError if not m numbers (or not finite, with ``finite``)."""
        target = np.asarray(target, dtype=np.float64)
        if target.shape != (self.m,) or (finite and not np.all(np.isfinite(target))):
            raise DivergenceError(
                controller.step_index, controller.time, f"desired point is not {self.m} finite numbers"
            )
        if not target.flags.c_contiguous:
            target = np.ascontiguousarray(target)
        return target

    def _disturb(self, controller: "MultistepController", t: float) -> None:
        """Draw this step's noise from the controller's generator: q̂ first, then w on ν (as fltve_lab.model.literal)."""
        disturbance = controller.disturbance
        noisy = disturbed = False
        if disturbance is not None and disturbance.active:
            if disturbance.joint_noise_std != 0:
                self.measured[:] = disturbance.measure(self.hist[0, : self.n])
                noisy = True
            self.nu_disturbance[:] = disturbance.on_nu(t, self.nu_disturbance.size)
            disturbed = True
        if noisy is not self._noisy or disturbed is not self._disturbed:
            self._noisy, self._disturbed = noisy, disturbed
            self._written = None

    def _sync_settings(self, home_gain: float, literal: bool) -> None:
        """Write c, the band mode, the disturbance flags and the literal flag, only when they change.

        A write is a numba call (~0.5 µs); the check costs a few attribute reads.
        """
        written = self._written
        if written is None or written[0] != home_gain or written[1] is not literal:
            set_step_settings(self.state, float(home_gain), self._band_mode, self._noisy, self._disturbed, literal)
            self._written = (home_gain, literal)

    def _kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.measured if self._noisy else self.hist[0, : self.n]
        position, jacobian = checked_kinematics(self.kinematics, q.copy())
        return np.ascontiguousarray(position, dtype=np.float64), np.ascontiguousarray(jacobian, dtype=np.float64)

    def _finish(self, controller: "MultistepController", status: int, target: np.ndarray) -> np.ndarray:
        if status != S.OK:
            t = controller.time
            if status == S.BAD_TARGET:
                raise DivergenceError(controller.step_index, t, f"desired point is not {self.m} finite numbers")
            if status == S.SINGULAR:
                raise DivergenceError(controller.step_index, t, "linear algebra failed: Singular matrix")
            kind = {S.NONFINITE: "nonfinite", S.EXPLODED: "exploded"}.get(status, "jumped")
            raise DivergenceError(controller.step_index, t, divergence_reason(controller, kind, target))
        return self.hist[0, : self.n].copy()

    def _commit_increment(self, target: np.ndarray, increment) -> int:
        self.inc[:] = increment
        return commit(self.state, target)

    def step(self, controller: "MultistepController", target) -> np.ndarray:
        """One step of (18) or (19) (the contract: :meth:`MultistepController.step`), :meth:`_fallback`'s
        increment committed where the kernel falls back."""
        target = self._target(controller, target)
        self.sync(controller)
        position, jacobian = (None, None) if self.planar else self._kinematics()
        status = _compiled(self.kernel, self.planar)(self.state, target, position, jacobian, controller.gain, controller.dt)
        if status == S.FALLBACK:
            status = self._commit_increment(target, self._fallback())
        return self._finish(controller, status, target)


class FltveEngine(StepEngine):
    """The compiled step of algorithm (18) for one :class:`FltveController`."""

    width_factor = 3
    kernel = staticmethod(fltve_step)

    def __init__(self, kinematics: Kinematics, formula: Formula, startup: str):
        self._limits_source: tuple | None = None
        self._task_source: object = _UNSET
        super().__init__(kinematics, formula, startup, task_rows=0)

    def _sync_limits(self, limits, t: float) -> None:
        if type(limits) is ConstantBand:
            source = (limits, limits.center, limits.half_width)
            cached = self._limits_source
            if cached is not None and cached[0] is source[0] and cached[1] is source[1] and cached[2] is source[2]:
                return
            center = np.asarray(limits.center, dtype=float)
            if center.shape != (self.n,):
                raise ConfigurationError(f"joint band has {center.size} centres for a robot of {self.n} joints")
            self.band[0] = center
            self.band[1] = limits.half_width
            self._set_band_mode(0)
            self._limits_source = source
            return
        self._limits_source = None
        for row, values in enumerate((*limits.bounds(t), *limits.rates(t))):  # q⁻, q⁺, q̇⁻, q̇⁺
            self.band[row] = values
        self._set_band_mode(1)

    def _set_band_mode(self, mode: int) -> None:
        if mode != self._band_mode:
            self._band_mode = mode
            self._written = None

    def _sync_task(self, task, t: float) -> None:
        if task is self._task_source:
            return
        n = self.n
        if task is None:
            rows, block = 0, None
        else:
            a, b, d = (np.asarray(x, dtype=float) for x in task.matrices(t, n))
            rows = a.shape[0] if a.ndim == 2 else -1
            if a.shape != (rows, n) or b.shape != (rows, n) or d.shape != (rows,):
                raise ConfigurationError(
                    f"linear task must give A ({rows}, {n}), B ({rows}, {n}), d ({rows},); "
                    f"got {a.shape}, {b.shape}, {d.shape}"
                )
            block = np.hstack([a, b, d[:, None]])  # rows [A | B | d]
        if rows != self.j:
            self._build(rows, keep=(self.hist.copy(), self.samples.copy(), step_counters(self.state)))
            self._limits_source = None
        if block is not None:
            self.task_block[:] = block
        # Only tasks known to be constant are cached; any other is asked again every step.
        self._task_source = task if (task is None or type(task) is PostureTask) else _UNSET

    def sync(self, controller: "FltveController") -> None:
        """The controller's settings at t_k into the state: task, band, home posture, disturbance, flags."""
        t = controller.time
        # Task first: a change in its row count rebuilds the state (and forgets the band).
        self._sync_task(controller.task, t)
        self._sync_limits(controller.limits, t)
        if not self._home_set:  # the home posture is fixed: only a rebuilt state needs it again
            self.home[:] = controller.home
            self._home_set = True
        self._disturb(controller, t)
        self._sync_settings(controller.home_gain, controller.solver == "pinv")

    def _fallback(self) -> np.ndarray:
        """The increment by the literal pinv of W as printed in (9), the pull added back."""
        n = self.n
        increment = min_norm_pinv(assemble_w(self.c_rows, self.hist[0, n : 2 * n], self.hist[0, 2 * n :]), self.nu)
        increment[:n] += self.pull  # nu holds ν̃ − W ι ż_b, pull p (zero when c = 0)
        return increment


class ConventionalEngine(StepEngine):
    """The compiled step of algorithm (19) for one :class:`ConventionalController`."""

    kernel = staticmethod(conventional_step)

    def sync(self, controller: "ConventionalController") -> None:
        """The controller's disturbance at t_k into the state."""
        self._disturb(controller, controller.time)
        self._sync_settings(0.0, False)

    def _fallback(self) -> np.ndarray:
        """J⁺ ν̃ of (19) by least squares."""
        return np.linalg.lstsq(self.c_rows.copy(), self.nu[: self.m].copy(), rcond=None)[0]


Increment = Callable[[np.ndarray, float, np.ndarray, np.ndarray], np.ndarray]
"""increment(z_k as measured, t_k, l_d(t_k), l̇_d(t_k)) → ι ż_k."""


class IncrementEngine(StepEngine):
    """The step of a controller whose increment ι ż_k (:data:`Increment`) is Python's (QP IK on pink).

    The same step state, priming, online l̇_d (ι = ``dt`` in seconds), multistep update,
    divergence checks and messages as the compiled steps (:func:`fltve_lab.numerics.multistep.commit`).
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
        target = self._target(controller, target, finite=True)  # the kernel's check, before Python's increment
        measured = self.hist[0].copy()
        disturbance = controller.disturbance
        if disturbance is not None and disturbance.joint_noise_std != 0:
            measured[: self.n] = disturbance.measure(measured[: self.n])
        with np.errstate(all="ignore"):
            increment = self.increment(measured, controller.time, target, self.target_rate(target))
        return self._finish(controller, self._commit_increment(target, increment), target)


@cache
def _compiled(kernel, planar: bool):
    """The step kernel's specialisation for (state, target, f, J, h, ι): f, J None for a planar arm.

    Bound once per process, so a step pays no per-call type dispatch (:func:`fltve_lab.numerics._jit.specialisation`);
    ``_target`` and ``_kinematics`` make the arrays C-contiguous float64 as the signature says.
    """
    vector = types.float64[::1]
    kinematics = (types.none, types.none) if planar else (vector, types.float64[:, ::1])
    return specialisation(kernel, STEP_STATE_TYPE, vector, *kinematics, types.float64, types.float64)


def divergence_reason(controller: "MultistepController", kind: str, target: np.ndarray) -> str:
    """Why a new state was rejected (``kind`` "nonfinite", "exploded" or "jumped"), with what a user
    needs to act on it: the controller is still at z(t_k), ``target`` is l_d(t_k)."""
    reason = {
        "nonfinite": "non-finite state (NaN or inf)",
        "exploded": f"state exploded beyond {S.EXPLOSION_LIMIT:g}",
        "jumped": f"the state jumped by more than {S.MAX_STEP_CHANGE:.4g} in one step (exploding oscillation)",
    }[kind]
    low, high = controller.formula.stable_h_range
    if not low < controller.gain < high:
        return reason + f"; h = {controller.gain:g} is outside the stable range ({low:g}, {high:.4f}) of {controller.formula.label}"
    try:
        position, jacobian = checked_kinematics(controller.kinematics, controller.q)
        distance = float(np.linalg.norm(position - target))
        sigma_min = float(np.linalg.svd(jacobian, compute_uv=False)[-1])
    except (FltveError, NonFiniteKinematics, np.linalg.LinAlgError, ValueError):
        return reason  # the diagnosis must never mask the divergence itself
    return reason + f"; the target is {distance:.3g} m from the end effector and σ_min(J) = {sigma_min:.2g} m/rad"


_UNSET = object()  # no task cached yet (None is a task: layer 4 off)
