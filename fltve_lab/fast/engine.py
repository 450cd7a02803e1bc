"""The step of FltveController (18) and ConventionalController (19): its explicit state and its one call.

A :class:`StepEngine` is owned by its controller and holds the whole state of the step: the
history z_k, z_{k−1}, … as rows of one flat float64 buffer (:attr:`StepEngine.hist`), the path
samples of the backward difference, and the scratch blocks of the kernels
(:mod:`fltve_lab.fast.kernels`); every step is one numba call. The controller hands the engine
its settings (h, c, band, task, disturbance) at each step; the engine never writes the
controller.

What runs compiled, and what is evaluated in Python before the call:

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
* the solve: the Schur complement of :func:`~fltve_lab.model.solvers.min_norm_structured` with its
  fallback rule; when it falls back (cond(S) > 1e6, a joint with both slacks at zero), and on
  every step with ``solver="pinv"``, the increment is the literal pseudo-inverse of W
  (:func:`~fltve_lab.model.solvers.min_norm_pinv`; ``lstsq`` for (19)) and the kernel commits it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fltve_lab.errors import ConfigurationError, DivergenceError, FltveError
from fltve_lab.fast import kernels as K
from fltve_lab.formulas import Formula
from fltve_lab.model.kinematics import Kinematics, NonFiniteKinematics, PlanarArm, checked_kinematics
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.solvers import assemble_w, min_norm_pinv
from fltve_lab.model.tasks import PostureTask

if TYPE_CHECKING:  # pragma: no cover - annotations only: the controllers import this module
    from fltve_lab.control.controllers import ConventionalController, FltveController, MultistepController

__all__ = ["StepEngine", "FltveEngine", "ConventionalEngine", "divergence_reason", "EXPLOSION_LIMIT", "MAX_STEP_CHANGE"]

EXPLOSION_LIMIT = K.EXPLOSION_LIMIT
"""A state entry beyond this (radians or slack units) counts as divergence."""

MAX_STEP_CHANGE = K.MAX_STEP_CHANGE
"""A state entry changing by more than half a turn in one sampling gap counts as divergence.

Legitimate motion moves a joint by ι·q̇ per step (≈0.1 rad at ι = 0.1 s on the paper's path);
an unstable gain grows an oscillation by the spectral radius every step and crosses this fast.
"""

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


class StepEngine:
    """The state of one controller's step (buffers, history, path samples) and its Python half.

    Args:
        kinematics: The arm (f, J).
        formula: The multistep formula (its coefficients are written into the buffer).
        startup: "rest" or "euler" (the first p − 1 steps then use Euler).
        task_rows: Rows j of the layer-4 task the buffers are sized for (resized when it changes).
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
        self._literal: bool | None = None  # the I_LITERAL slot's value (None: not written yet)
        if keep is not None:
            (hist, samples), counters = keep
            self.hist[:] = hist
            self.samples[:] = samples
            self.ibuf[K.I_NSAMP], self.ibuf[K.I_K] = counters

    def reset(self, initial_state: np.ndarray) -> None:
        """Back to t₀: every history row z(t₀) ("rest"), no path samples."""
        self.hist[:] = initial_state
        self.samples[:] = 0.0
        self.ibuf[K.I_NSAMP] = 0
        self.ibuf[K.I_K] = 0

    def prime_states(self, past_states: np.ndarray) -> None:
        """z(t₋₁), z(t₋₂), … (newest first) as the history rows after z(t₀)."""
        self.hist[1:] = past_states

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
        """Draw this step's noise from the controller's generator: q̂ first, then w on ν (as fltve_lab.model.literal)."""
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
            kind = {K.NONFINITE: "nonfinite", K.EXPLODED: "exploded"}.get(status, "jumped")
            raise DivergenceError(controller.step_index, t, divergence_reason(controller, kind, target))
        return self.hist[0, : self.n].copy()

    def _commit_increment(self, controller: "MultistepController", target: np.ndarray, increment) -> int:
        self.inc[:] = increment
        return K.commit(self.fbuf, self.ibuf, target)


class FltveEngine(StepEngine):
    """The compiled step of algorithm (18) for one :class:`FltveController`."""

    width_factor = 3

    def __init__(self, kinematics: Kinematics, formula: Formula, startup: str):
        self._limits_source: tuple | None = None
        self._task_source: object = _UNSET
        super().__init__(kinematics, formula, startup, task_rows=0)

    def _sync_home(self, controller: "FltveController") -> None:
        """The home gain c and q(t₀) of the repeatable variant into the HOME block (every step: c may change)."""
        home = self.home
        home[0] = controller.home_gain
        if not self._home_set:  # q(t₀) is fixed; only a rebuilt buffer needs it again
            home[1:] = controller.home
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
        target = self._target(controller, target)
        t = controller.time
        literal = controller.solver == "pinv"
        if literal is not self._literal:  # written only on a change: it costs a µs fraction per step
            self.ibuf[K.I_LITERAL] = literal
            self._literal = literal
        # Task first: a change in its row count reallocates the buffers (and forgets the band).
        self._sync_task(controller, controller.task, t)
        self._sync_limits(controller.limits, t)
        self._sync_home(controller)
        self._disturb(controller, t)
        h = controller.gain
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


class ConventionalEngine(StepEngine):
    """The compiled step of algorithm (19) for one :class:`ConventionalController`."""

    width_factor = 1

    def step(self, controller: "ConventionalController", target) -> np.ndarray:
        """One step of (19); see :meth:`MultistepController.step` for the contract."""
        target = self._target(controller, target)
        self._disturb(controller, controller.time)
        h = controller.gain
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


def divergence_reason(controller: "MultistepController", kind: str, target: np.ndarray) -> str:
    """Why a new state was rejected, with what a user needs to act on it.

    Args:
        controller: The controller, still at its last good state z(t_k).
        kind: "nonfinite", "exploded" or "jumped".
        target: l_d(t_k).
    """
    reason = {
        "nonfinite": "non-finite state (NaN or inf)",
        "exploded": f"state exploded beyond {EXPLOSION_LIMIT:g}",
        "jumped": f"the state jumped by more than {MAX_STEP_CHANGE:.4g} in one step (exploding oscillation)",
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


class _Unset:
    def __repr__(self) -> str:
        return "<unset>"


_UNSET = _Unset()
