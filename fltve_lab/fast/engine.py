"""Compiled back ends of :class:`~fltve_lab.controllers.FltveController` and
:class:`~fltve_lab.controllers.ConventionalController` (``backend="fast"``, the default).

An engine owns the controller's history as rows of one flat float64 buffer (the controller's
``_history`` list holds views of those rows, so ``state``, ``q``, ``slack_upper`` and
``slack_lower`` read the live state without any change) and runs each step in one numba call
(:mod:`fltve_lab.fast.kernels`).

What runs compiled, and what falls back to Python/numpy within the same step:

* kinematics: :class:`~fltve_lab.kinematics.PlanarArm` is evaluated inside the kernel; any other
  :class:`~fltve_lab.kinematics.Kinematics` (e.g. pinocchio's ``UrdfKinematics``) is called once
  per step for f(q), J(q), and the kernel does the rest;
* limits: a :class:`~fltve_lab.limits.ConstantBand` is read inside the kernel (treated as
  immutable: assign a new band, or new ``center``/``half_width`` arrays, to change it); any other
  :class:`~fltve_lab.limits.JointLimits` is evaluated in Python every step (q⁻, q⁺, q̇⁻, q̇⁺);
* task: None and :class:`~fltve_lab.tasks.PostureTask` are constant and cached; any other
  :class:`~fltve_lab.tasks.LinearTask` is evaluated in Python every step;
* formula and start-up: any :class:`~fltve_lab.formulas.Formula`, "rest" or "euler";
* disturbances (:class:`~fltve_lab.disturbances.Disturbance`): the noise is drawn in Python from
  the same generator in the same order as the numpy path (q̂, then w), the kernel evaluates f, J
  and the ν̃ rows at q̂ and adds ι w to ν̃;
* the solve: the Schur complement of :func:`~fltve_lab.solvers.min_norm_structured` with its
  fallback rule; when it falls back (cond(S) > 1e6, a joint with both slacks at zero) the step
  calls numpy's literal ``pinv`` (FLTVE) or ``lstsq`` (conventional) for that step only.

The literal ``solver="pinv"`` is never run here: it is the reference and stays on numpy.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.fast import kernels as K
from fltve_lab.kinematics import PlanarArm, checked_kinematics
from fltve_lab.limits import ConstantBand
from fltve_lab.solvers import assemble_w, min_norm_pinv
from fltve_lab.tasks import PostureTask

if TYPE_CHECKING:  # pragma: no cover
    from fltve_lab.controllers import ConventionalController, FltveController, MultistepController

__all__ = ["FltveEngine", "ConventionalEngine", "for_controller", "numpy_only", "hand_over"]

_ORDER = (
    K.O_HIST, K.O_SAMP, K.O_COEF, K.O_COEF_EULER, K.O_BAND, K.O_TASK, K.O_LEN, K.O_C, K.O_NU,
    K.O_INC, K.O_NEW, K.O_W, K.O_V, K.O_S, K.O_A, K.O_RHS, K.O_CV, K.O_RATE, K.O_POS, K.O_QHAT,
    K.O_WNU, K.O_HOME, K.O_PULL,
)


def _allocate(n: int, m: int, j: int, p: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """fbuf, ibuf for the given sizes, with the offsets of every block set."""
    r = m + j
    sizes = {
        K.O_HIST: p * width, K.O_SAMP: 3 * m, K.O_COEF: p + 1, K.O_COEF_EULER: 2, K.O_BAND: 4 * n,
        K.O_TASK: j * (2 * n + 1), K.O_LEN: n, K.O_C: r * n, K.O_NU: r + 2 * n, K.O_INC: width,
        K.O_NEW: width, K.O_W: n, K.O_V: n, K.O_S: r * r, K.O_A: r * r, K.O_RHS: r, K.O_CV: n,
        K.O_RATE: m, K.O_POS: m, K.O_QHAT: n, K.O_WNU: r + 2 * n,
        K.O_HOME: n + 1, K.O_PULL: n,
    }
    ibuf = np.zeros(K.I_SIZE, dtype=np.int64)
    offset = 0
    for slot in _ORDER:
        ibuf[slot] = offset
        offset += sizes[slot]
    ibuf[K.I_N], ibuf[K.I_M], ibuf[K.I_J], ibuf[K.I_P], ibuf[K.I_WIDTH] = n, m, j, p, width
    return np.zeros(max(offset, 1)), ibuf


class _Engine:
    """Buffers, views and the Python half of a compiled step (shared by both controllers)."""

    width_factor = 1

    def __init__(self, controller: "MultistepController", task_rows: int = 0):
        kinematics = controller.kinematics
        self.n = int(kinematics.n_joints)
        self.m = int(kinematics.task_dim)
        self.kinematics = kinematics
        self.planar = isinstance(kinematics, PlanarArm)
        self.formula = controller.formula
        self.euler_steps = self.formula.steps - 1 if controller.startup == "euler" else 0
        self._build(task_rows)

    def _build(self, task_rows: int, keep: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        n, m, p = self.n, self.m, self.formula.steps
        width = self.width_factor * n
        self.j = task_rows
        self.fbuf, self.ibuf = _allocate(n, m, task_rows, p, width)
        self.ibuf[K.I_PCOEF] = p
        self.ibuf[K.I_EULER_STEPS] = self.euler_steps
        fbuf, ibuf = self.fbuf, self.ibuf

        def block(slot: int, size: int) -> np.ndarray:
            return fbuf[ibuf[slot] : ibuf[slot] + size]

        r = m + task_rows
        self.hist = block(K.O_HIST, p * width).reshape(p, width)
        self.samples = block(K.O_SAMP, 3 * m).reshape(3, m)
        block(K.O_COEF, p + 1)[:] = np.concatenate([[self.formula.b], self.formula.a])
        block(K.O_COEF_EULER, 2)[:] = (1.0, 1.0)
        self.band = block(K.O_BAND, 4 * n).reshape(4, n)
        self.task_block = block(K.O_TASK, task_rows * (2 * n + 1)).reshape(task_rows, 2 * n + 1)
        if self.planar:
            block(K.O_LEN, n)[:] = self.kinematics.link_lengths
        self.c_rows = block(K.O_C, r * n).reshape(r, n)
        self.nu = block(K.O_NU, r + 2 * n)
        self.inc = block(K.O_INC, width)
        self.new = block(K.O_NEW, width)
        self.measured = block(K.O_QHAT, n)
        self.nu_disturbance = block(K.O_WNU, (r + 2 * n) if self.width_factor == 3 else m)
        self.home = block(K.O_HOME, n + 1)  # c (1/s), q(t₀): set by FltveEngine._sync_home
        self.pull = block(K.O_PULL, n)
        self._home_set = False
        if keep is not None:
            (hist, samples), counters = keep
            self.hist[:] = hist
            self.samples[:] = samples
            self.ibuf[K.I_NSAMP], self.ibuf[K.I_K] = counters

    def rows(self) -> list[np.ndarray]:
        """Views of the history rows z_k, z_{k−1}, … (what the controller keeps as ``_history``)."""
        return [self.hist[i] for i in range(self.hist.shape[0])]

    def reset(self, initial_state: np.ndarray) -> list[np.ndarray]:
        """Back to t₀: every history row z(t₀) ("rest"), no path samples; returns :meth:`rows`."""
        self.hist[:] = initial_state
        self.samples[:] = 0.0
        self.ibuf[K.I_NSAMP] = 0
        self.ibuf[K.I_K] = 0
        return self.rows()

    def prime_samples(self, past_targets: np.ndarray) -> None:
        """l_d(t₋₁), … (newest first) as the path history of the backward difference."""
        self.samples[:] = 0.0
        self.samples[: past_targets.shape[0]] = past_targets
        self.ibuf[K.I_NSAMP] = past_targets.shape[0]

    def _target(self, controller: "MultistepController", target) -> np.ndarray:
        target = np.asarray(target, dtype=np.float64)
        if target.shape != (self.m,):
            raise DivergenceError(
                controller.step_index, controller.time, f"desired point is not {self.m} finite numbers"
            )
        if not target.flags.c_contiguous:
            target = np.ascontiguousarray(target)
        return target

    def _disturb(self, controller: "MultistepController", t: float) -> None:
        """Draw this step's noise in the numpy path's order: q̂ first, then w on ν (same RNG)."""
        disturbance = controller.disturbance
        flags = 0
        if disturbance is not None and disturbance.active:
            if disturbance.joint_noise_std != 0:
                self.measured[:] = disturbance.measure(self.hist[0, : self.n])
                flags |= 1
            w = disturbance.on_nu(t, self.nu_disturbance.size)
            self.nu_disturbance[:] = w
            flags |= 2
        self.ibuf[K.I_DISTURB] = flags

    def _kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        q = self.measured if self.ibuf[K.I_DISTURB] & 1 else self.hist[0, : self.n]
        position, jacobian = checked_kinematics(self.kinematics, q.copy())
        return (
            np.ascontiguousarray(position, dtype=np.float64),
            np.ascontiguousarray(jacobian, dtype=np.float64),
        )

    def _finish(self, controller: "MultistepController", status: int, target: np.ndarray) -> np.ndarray:
        if status != K.OK:
            t = controller.time
            if status == K.BAD_TARGET:
                raise DivergenceError(controller.step_index, t, f"desired point is not {self.m} finite numbers")
            if status == K.SINGULAR:
                raise DivergenceError(controller.step_index, t, "linear algebra failed: Singular matrix")
            raise DivergenceError(controller.step_index, t, _divergence_reason(controller, status, target))
        controller.step_index += 1
        return self.hist[0, : self.n].copy()

    def _commit_increment(self, controller: "MultistepController", target: np.ndarray, increment) -> int:
        self.inc[:] = increment
        return K.commit(self.fbuf, self.ibuf, target)


class FltveEngine(_Engine):
    """The compiled step of algorithm (18) for one :class:`FltveController`."""

    width_factor = 3

    def __init__(self, controller: "FltveController"):
        self._limits_source: tuple | None = None
        self._task_source: object = _UNSET
        super().__init__(controller, task_rows=0)

    def _sync_home(self, controller: "FltveController") -> None:
        """The home gain c and q(t₀) of the repeatable variant into the HOME block (every step: c may change)."""
        home = self.home
        home[0] = controller._home_gain
        if not self._home_set:  # q(t₀) is fixed; only a rebuilt buffer needs it again
            home[1:] = controller._initial_state[: self.n]
            self._home_set = True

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
            self.ibuf[K.I_BAND_MODE] = 0
            self._limits_source = source
            return
        self._limits_source = None
        lower, upper = limits.bounds(t)
        lower_rate, upper_rate = limits.rates(t)
        band = self.band
        band[0] = lower
        band[1] = upper
        band[2] = lower_rate
        band[3] = upper_rate
        self.ibuf[K.I_BAND_MODE] = 1

    def _sync_task(self, controller: "FltveController", task, t: float) -> None:
        if task is self._task_source:
            return
        n = self.n
        if task is None:
            rows = 0
            matrices = None
        else:
            a, b, d = (np.asarray(x, dtype=float) for x in task.matrices(t, n))
            rows = a.shape[0] if a.ndim == 2 else -1
            if a.shape != (rows, n) or b.shape != (rows, n) or d.shape != (rows,):
                raise ConfigurationError(
                    f"linear task must give A ({rows}, {n}), B ({rows}, {n}), d ({rows},); "
                    f"got {a.shape}, {b.shape}, {d.shape}"
                )
            matrices = (a, b, d)
        if rows != self.j:
            self._build(rows, keep=((self.hist.copy(), self.samples.copy()), (self.ibuf[K.I_NSAMP], self.ibuf[K.I_K])))
            controller._history = self.rows()
            self._limits_source = None
        if matrices is not None:
            a, b, d = matrices
            self.task_block[:, :n] = a
            self.task_block[:, n : 2 * n] = b
            self.task_block[:, 2 * n] = d
        # Only tasks known to be constant are cached; any other is asked again every step.
        self._task_source = task if (task is None or type(task) is PostureTask) else _UNSET

    def step(self, controller: "FltveController", target) -> np.ndarray:
        """One step of (18); see :meth:`MultistepController.step` for the contract."""
        if numpy_only(controller):
            hand_over(controller, self)
            return controller.step(target)
        target = self._target(controller, target)
        t = controller.time
        # Task first: a change in its row count reallocates the buffers (and forgets the band).
        self._sync_task(controller, controller.task, t)
        self._sync_limits(controller.limits, t)
        self._sync_home(controller)
        self._disturb(controller, t)
        h = controller._gain
        if self.planar:
            status = K.fltve_step_planar(self.fbuf, self.ibuf, target, h, controller.dt)
        else:
            position, jacobian = self._kinematics()
            status = K.fltve_step_given(self.fbuf, self.ibuf, target, position, jacobian, h, controller.dt)
        if status == K.FALLBACK:
            n = self.n
            gamma, theta = self.hist[0, n : 2 * n], self.hist[0, 2 * n :]
            try:
                increment = min_norm_pinv(assemble_w(self.c_rows, gamma, theta), self.nu)
                increment[:n] += self.pull  # NU holds ν̃ − W ι ż_b, PULL p (zero when c = 0)
            except np.linalg.LinAlgError as error:
                raise DivergenceError(controller.step_index, t, f"linear algebra failed: {error}") from error
            status = self._commit_increment(controller, target, increment)
        return self._finish(controller, status, target)


class ConventionalEngine(_Engine):
    """The compiled step of algorithm (19) for one :class:`ConventionalController`."""

    width_factor = 1

    def step(self, controller: "ConventionalController", target) -> np.ndarray:
        """One step of (19); see :meth:`MultistepController.step` for the contract."""
        if numpy_only(controller):
            hand_over(controller, self)
            return controller.step(target)
        target = self._target(controller, target)
        self._disturb(controller, controller.time)
        h = controller._gain
        if self.planar:
            status = K.conventional_step_planar(self.fbuf, self.ibuf, target, h, controller.dt)
        else:
            position, jacobian = self._kinematics()
            status = K.conventional_step_given(self.fbuf, self.ibuf, target, position, jacobian, h, controller.dt)
        if status == K.FALLBACK:
            try:
                increment = np.linalg.lstsq(self.c_rows.copy(), self.nu[: self.m].copy(), rcond=None)[0]
            except np.linalg.LinAlgError as error:
                raise DivergenceError(controller.step_index, controller.time, f"linear algebra failed: {error}") from error
            status = self._commit_increment(controller, target, increment)
        return self._finish(controller, status, target)


def _divergence_reason(controller: "MultistepController", status: int, target: np.ndarray) -> str:
    """The numpy path's message for a rejected state (one function serves both paths)."""
    from fltve_lab.controllers import divergence_reason

    kind = {K.NONFINITE: "nonfinite", K.EXPLODED: "exploded"}.get(status, "jumped")
    return divergence_reason(controller, kind, target)


def numpy_only(controller: "MultistepController") -> bool:
    """Whether this step needs the numpy path: the literal pinv solver (the reference)."""
    return getattr(controller, "solver", "structured") == "pinv"


def hand_over(controller: "MultistepController", engine: "_Engine") -> None:
    """Give the controller back to the numpy path for good, state and path history intact.

    Used when a setting the kernels do not cover appears mid-run (solver="pinv").
    """
    from fltve_lab.paths import BackwardDifference

    controller._history = [row.copy() for row in engine.rows()]
    derivative = BackwardDifference(controller.dt)
    derivative._samples = [engine.samples[i].copy() for i in range(int(engine.ibuf[K.I_NSAMP]))]
    controller._derivative = derivative
    controller._fast = None


def for_controller(controller: "MultistepController", previous: "_Engine | None" = None) -> "_Engine | None":
    """The engine for ``controller``, or None when it must run on numpy.

    numpy is used for the literal ``solver="pinv"`` and subclasses that
    override the maths (``_increment`` or ``linear_system``), which the kernels would not see.
    ``previous`` is reused when it still fits (reset keeps its buffers).
    """
    from fltve_lab.controllers import ConventionalController, FltveController

    if numpy_only(controller):
        return None
    kind = type(controller)
    if isinstance(controller, FltveController):
        if kind._increment is not FltveController._increment or kind.linear_system is not FltveController.linear_system:
            return None
        engine_class = FltveEngine
    elif isinstance(controller, ConventionalController):
        if kind._increment is not ConventionalController._increment:
            return None
        engine_class = ConventionalEngine
    else:
        return None
    if (
        type(previous) is engine_class
        and previous.formula is controller.formula
        and previous.kinematics is controller.kinematics
    ):
        return previous
    return engine_class(controller)


class _Unset:
    def __repr__(self) -> str:
        return "<unset>"


_UNSET = _Unset()
