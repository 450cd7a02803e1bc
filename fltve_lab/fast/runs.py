"""Whole runs compiled end to end: :func:`fltve_lab.run.simulate.simulate`'s loop, and sweeps in parallel.

:func:`simulate_steps` is the stepping loop of :func:`~fltve_lab.run.simulate.simulate` for a planar
arm on the paper's path or a circle (any 2-D basis): it calls the very step kernels the
controller's engine calls (:func:`~fltve_lab.fast.kernels.fltve_step_planar`,
:func:`~fltve_lab.fast.kernels.conventional_step_planar`) on the engine's own buffers, stores
z(t_{k+1}) and samples l_d(t_{k+1}) like the Python loop, and stops at the first step that is
not a plain committed step (a pinv/lstsq fallback or a divergence), which the caller then runs
through ``controller.step`` (same fallback, same exception and message). The traces are thus
those of the per-step path, bit for bit.

The rest of this module runs whole FLTVE sweeps in parallel over configurations (numba ``prange``).

One configuration is a planar arm at q(t₀) with a constant band q(t₀) ± w, the posture task on
or off, a sampling gap ι, a gain h, and the paper's path or a circle through f(q(t₀)). The run is
exactly :func:`fltve_lab.run.simulate.simulate` of the same :class:`~fltve_lab.run.config.RunConfig`
(same kernels as the controller's fast step, same start-up, same divergence checks, the metrics
of :func:`~fltve_lab.run.results.compute_metrics`), without storing the traces: the errors of the
last half are kept for the median, everything else is a running max.

The rare pinv fallback runs inside the kernel through numba's ``np.linalg.pinv`` (LAPACK gesdd
like numpy's, same 1e-15 cutoff).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, NamedTuple

import numba
import numpy as np

from fltve_lab.errors import DivergenceError
from fltve_lab.fast import kernels as K
from fltve_lab.fast._jit import jit
from fltve_lab.fast.engine import ConventionalEngine, FltveEngine
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import CirclePath, PaperPath
from fltve_lab.model.tasks import PostureTask

RATE_STEP = 2e-3
"""Step δ (s) of the central difference for l̇_d(t) in (10): truncation δ⁴|l_d⁽⁵⁾|/30 and
round-off ε|l_d|/δ balance near a few ms on the paper's path (both ≲ 1e-12 m/s)."""

if TYPE_CHECKING:  # pragma: no cover
    from collections.abc import Callable

    from fltve_lab.control.controllers import MultistepController
    from fltve_lab.fast.engine import StepEngine
    from fltve_lab.model.paths import Path
    from fltve_lab.run.reference import ContinuousSystem

__all__ = ["PATH_PAPER", "PATH_CIRCLE", "OUT_FIELDS", "CompiledLoop", "compiled_engine", "path_point", "path_spec", "run_simulate_loop", "simulate_steps", "sweep_planar_fltve"]

PATH_PAPER = 0
PATH_CIRCLE = 1

OUT_FIELDS = (
    "steady_error_median",
    "steady_error_max",
    "max_limit_violation",
    "max_posture_drift",
    "steps_done",
    "status",
    "failed_step",
    "fallback_steps",
    "cycles",
    "cycle_change",
)
"""Columns of the ``out`` array of :func:`sweep_planar_fltve` (status: a kernels status code;
cycles and cycle_change as :func:`fltve_lab.run.cycles.cycle_metrics`, cycle_change NaN before the
first period ends)."""


@jit(inline="always")
def _path(kind, params, t, out):
    # params: offset x, offset y, scale (paper) or radius (circle), period (circle)
    if kind == PATH_PAPER:
        s8 = math.sin(math.pi * t / 8)
        x = (3 * s8 + 3 * s8) * math.cos(math.pi * t / 12) / 10
        y = 3 * (s8 / 3 + s8) * math.sin(math.pi * t / 12) / 10
        out[0] = params[0] + params[2] * (x * 1.0 + y * 0.0)
        out[1] = params[1] + params[2] * (x * 0.0 + y * 1.0)
    else:
        phase = 2 * math.pi * t / params[3]
        u = math.cos(phase) - 1
        v = math.sin(phase)
        out[0] = params[0] + params[2] * (u * 1.0 + v * 0.0)
        out[1] = params[1] + params[2] * (u * 0.0 + v * 1.0)


@jit
def path_point(kind, offset, basis, size, period, t, out):
    """l_d(t) of :class:`~fltve_lab.model.paths.PaperPath` (kind 0) or :class:`~fltve_lab.model.paths.CirclePath` (1).

    Same expressions in the same order as their ``position`` methods (offset + size (u b₀ + v b₁),
    b the 2 × m basis flat), so the samples are the Python ones bit for bit. ``size`` is the
    paper path's scale or the circle's radius; ``period`` is the circle's (unused for kind 0).
    """
    m = out.shape[0]
    if kind == PATH_PAPER:
        s8 = math.sin(math.pi * t / 8)
        u = (3 * s8 + 3 * s8) * math.cos(math.pi * t / 12) / 10
        v = 3 * (s8 / 3 + s8) * math.sin(math.pi * t / 12) / 10
    else:
        phase = 2 * math.pi * t / period
        u = math.cos(phase) - 1
        v = math.sin(phase)
    for d in range(m):
        out[d] = offset[d] + size * (u * basis[d] + v * basis[m + d])


@jit
def simulate_steps(fbuf, ibuf, conventional, h, dt, kind, offset, basis, size, period, first, stop, states, desired):
    """Steps k = first … stop−1 of simulate()'s loop in one call; returns (steps committed, status).

    ``fbuf``/``ibuf`` are a planar engine's buffers (band, task and disturbance flags already
    synchronised by the caller); ``desired[k]`` must hold l_d(t_k) on entry. Each committed step
    writes z(t_{k+1}) into ``states[k + 1]`` and l_d(t_{k+1}) into ``desired[k + 1]``. The loop
    stops before the first step whose kernel status is not OK (nothing of that step committed),
    returning that status; the caller runs that step through the controller.
    """
    width = ibuf[K.I_WIDTH]
    start = ibuf[K.O_HIST]
    for k in range(first, stop):
        target = desired[k]
        if conventional:
            status = K.conventional_step_planar(fbuf, ibuf, target, h, dt)
        else:
            status = K.fltve_step_planar(fbuf, ibuf, target, h, dt)
        if status != K.OK:
            return k - first, status
        row = states[k + 1]
        for i in range(width):
            row[i] = fbuf[start + i]
        path_point(kind, offset, basis, size, period, (k + 1) * dt, desired[k + 1])
    return stop - first, K.OK


@jit
def _observe(q, center, half, q_sum0):
    violation = -math.inf
    total = 0.0
    for i in range(q.shape[0]):
        lower = center[i] - half[i]
        upper = center[i] + half[i]
        violation = max(violation, max(q[i] - upper, lower - q[i]))
        total += q[i]
    return violation, abs(total - q_sum0)


@jit
def _pinv_increment(c, r, n, hist, nu, inc):
    """ι ż = W⁺ν̃ by numba's ``np.linalg.pinv`` (LAPACK gesdd like numpy's, same 1e-15 cutoff).

    A function of its own, not inline in the step loop: the loop then holds no allocation or
    LAPACK call, which keeps its hot path lean (measured ~0.2 µs per step cheaper).
    """
    width = 3 * n
    w = np.zeros((r + 2 * n, width))
    for a in range(r):
        for i in range(n):
            w[a, i] = c[a * n + i]
    for i in range(n):
        w[r + i, i] = 1.0
        w[r + i, n + i] = 2.0 * hist[n + i]
        w[r + n + i, i] = -1.0
        w[r + n + i, 2 * n + i] = 2.0 * hist[2 * n + i]
    solution = np.linalg.pinv(w) @ nu
    for i in range(width):
        inc[i] = solution[i]


@jit
def run_planar_fltve(
    lengths, q0, slack0, dt, gain, half_width, posture, home_gain, steps, path_kind, path_params, period, coef,
    euler_steps, out,
):
    """One configuration; writes the :data:`OUT_FIELDS` into ``out`` (length 10).

    ``home_gain`` is c (1/s) of the repeatable variant, pulling toward q(t₀) (0: the paper's step).
    ``period`` is the path's P in seconds: cycle k ends at step round(kP/ι), as
    :func:`fltve_lab.run.cycles.cycle_end_step`.
    """
    n = q0.shape[0]
    m = 2
    j = 1 if posture else 0
    r = m + j
    p = coef.shape[0] - 1
    width = 3 * n
    hist = np.empty(p * width)
    for s in range(p):
        for i in range(n):
            hist[s * width + i] = q0[i]
            hist[s * width + n + i] = slack0
            hist[s * width + 2 * n + i] = slack0
    samples = np.zeros(3 * m)
    c = np.zeros(r * n)
    nu = np.zeros(r + 2 * n)
    inc = np.zeros(width)
    new = np.zeros(width)
    weight = np.zeros(n)
    v = np.zeros(n)
    schur = np.zeros(r * r)
    eig = np.zeros(r * r)
    rhs = np.zeros(r)
    cvec = np.zeros(n)
    rate = np.zeros(m)
    pos = np.zeros(m)
    target = np.zeros(m)
    band = np.zeros(4 * n)
    center = q0
    half = np.full(n, half_width)
    for i in range(n):
        band[i] = center[i]
        band[n + i] = half[i]
    task = np.zeros(j * (2 * n + 1))
    for i in range(j * n):
        task[i] = 1.0  # posture: A = 1ᵀ, B = 0, d = 0
    euler = np.array([1.0, 1.0])
    pull = np.zeros(n)
    cycle_start = q0.copy()
    cycles = 0
    cycle_change = math.nan
    next_end = round(1 * period / dt)
    tail_start = steps // 2
    tail = np.empty(max(steps - tail_start, 1))
    steady_max = -math.inf
    q_sum0 = 0.0
    for i in range(n):
        q_sum0 += q0[i]
    violation, drift = _observe(q0, center, half, q_sum0)
    worst_violation = violation
    worst_drift = drift
    status = K.OK
    failed_step = -1
    fallbacks = 0
    done = 0
    count = 0
    # views of z_k made once: the history is shifted in place, so they stay z_k's blocks
    q = hist[:n]
    gamma = hist[n : 2 * n]
    theta = hist[2 * n : 3 * n]
    for k in range(steps):
        _path(path_kind, path_params, k * dt, target)
        K.planar_kinematics(lengths, q, pos, c)
        if k > 0:
            error = math.sqrt((pos[0] - target[0]) ** 2 + (pos[1] - target[1]) ** 2)
            if k - 1 >= tail_start:
                tail[k - 1 - tail_start] = error
                steady_max = max(steady_max, error)
        K.backward_difference(target, samples, count, dt, rate)
        K.fltve_nu(n, m, j, q, gamma, theta, target, rate, pos, band, 0, task, gain, dt, c, nu)
        if home_gain != 0.0:
            K.home_pull_rhs(c, r, n, q, q0, home_gain * dt, nu, pull)
        solved = K.structured_min_norm(c, r, n, gamma, theta, nu, inc, weight, v, schur, eig, rhs, cvec)
        if solved == K.FALLBACK:
            fallbacks += 1
            _pinv_increment(c, r, n, hist, nu, inc)
            solved = K.OK
        if solved == K.OK and home_gain != 0.0:
            K.add_pull(inc, pull, n)
        if solved != K.OK:
            status = solved
            failed_step = k
            break
        if k < euler_steps:
            solved = K.multistep_update(hist, width, inc, euler, 1, new)
        else:
            solved = K.multistep_update(hist, width, inc, coef, p, new)
        if solved != K.OK:
            status = solved
            failed_step = k
            break
        K.shift_history(hist, width, p, new, samples, m, target)
        count = min(count + 1, 3)
        done = k + 1
        if done == next_end:
            cycle_change = 0.0
            for i in range(n):
                cycle_change = max(cycle_change, abs(q[i] - cycle_start[i]))
                cycle_start[i] = q[i]
            cycles += 1
            next_end = round((cycles + 1) * period / dt)
        violation, drift = _observe(q, center, half, q_sum0)
        worst_violation = max(worst_violation, violation)
        worst_drift = max(worst_drift, drift)
    # the error after the last committed step: f(q(t_done)) − l_d(t_done)
    if done > 0:
        _path(path_kind, path_params, done * dt, target)
        K.planar_kinematics(lengths, q, pos, c)
        error = math.sqrt((pos[0] - target[0]) ** 2 + (pos[1] - target[1]) ** 2)
    # simulate() takes the last half of the errors that exist: recompute over done errors
    if done == steps:
        if done - 1 >= tail_start:
            tail[done - 1 - tail_start] = error
            steady_max = max(steady_max, error)
        out[0] = np.median(tail[: steps - tail_start])
        out[1] = steady_max
    else:
        out[0] = math.nan  # filled from the partial run by the caller (rare)
        out[1] = math.nan
    out[2] = worst_violation
    out[3] = worst_drift
    out[4] = done
    out[5] = status
    out[6] = failed_step
    out[7] = fallbacks
    out[8] = cycles
    out[9] = cycle_change


@jit(parallel=True)
def sweep_planar_fltve(lengths, q0, slack0, configs, steps, path_kind, path_params, period, coef, euler_steps, out):
    """All configurations in parallel: ``configs`` rows are (ι, h, half width rad, posture 0/1, home gain c 1/s).

    ``steps`` (int64 per row) is K = round(T/ι); ``out`` rows receive :data:`OUT_FIELDS`.
    """
    for index in numba.prange(configs.shape[0]):
        run_planar_fltve(
            lengths, q0, slack0, configs[index, 0], configs[index, 1], configs[index, 2], configs[index, 3] > 0.5,
            configs[index, 4], steps[index], path_kind, path_params, period, coef, euler_steps, out[index],
        )


# ---- simulate()'s loop, compiled ------------------------------------------------------------


class CompiledLoop(NamedTuple):
    """What :func:`run_simulate_loop` measured (the traces are written into the caller's arrays).

    Attributes:
        done: Steps committed (K unless the run diverged).
        failure: None, or the DivergenceError message of the step that failed (step ``done``).
        wall_s: Wall time of the stepping alone (compiled chunks plus any per-step fallbacks).
        step_times: Per-step cost for each committed step, seconds: a step of a compiled chunk is
            counted at its chunk's mean (chunk wall time / its steps), a step run through
            ``controller.step`` (a fallback) at its own wall time. Its median is ``step_us``.
    """

    done: int
    failure: str | None
    wall_s: float
    step_times: np.ndarray


def path_spec(path: "Path", m: int) -> tuple[int, np.ndarray, np.ndarray, float, float] | None:
    """(kind, offset, flat basis, size, period) of a path :func:`path_point` computes, else None."""
    if type(path) is PaperPath and path.dim == m:
        size, period, kind = float(path.scale), 0.0, PATH_PAPER
    elif type(path) is CirclePath and path.dim == m:
        size, period, kind = float(path.radius), float(path.period), PATH_CIRCLE
    else:
        return None
    offset = np.ascontiguousarray(path.offset, dtype=np.float64)
    basis = np.ascontiguousarray(path.basis, dtype=np.float64).ravel()
    return kind, offset, basis, size, period


def compiled_engine(controller: "MultistepController") -> "StepEngine | None":
    """The controller's fast engine if its whole run can go through :func:`simulate_steps`, else None.

    Covered: a planar arm with the structured solver, no active disturbance, and for
    FLTVE a :class:`~fltve_lab.model.limits.ConstantBand` with no task or a
    :class:`~fltve_lab.model.tasks.PostureTask` (the settings the engine caches between steps, so one
    synchronisation before the loop holds for the whole run).
    """
    engine = controller.engine
    if not engine.planar or getattr(controller, "literal_solver", False):
        return None
    disturbance = controller.disturbance
    if disturbance is not None and disturbance.active:
        return None
    if type(engine) is FltveEngine:
        if type(controller.limits) is not ConstantBand:
            return None
        if not (controller.task is None or type(controller.task) is PostureTask):
            return None
    elif type(engine) is not ConventionalEngine:
        return None
    return engine


def step_and_record(
    controller: "MultistepController", path: "Path", states: np.ndarray, desired: np.ndarray, k: int, dt: float
) -> float:
    """Step k of a run through the controller: z(t_{k+1}) into ``states``, l_d(t_{k+1}) into ``desired``.

    Returns:
        The wall time of the controller step alone, seconds.

    Raises:
        DivergenceError: The step failed; nothing was recorded.
    """
    started = time.perf_counter()
    controller.step(desired[k])
    elapsed = time.perf_counter() - started
    states[k + 1] = controller.state
    desired[k + 1] = path.position((k + 1) * dt)
    return elapsed


def run_simulate_loop(
    controller: "MultistepController",
    engine: "StepEngine | None",
    path: "Path",
    spec: tuple[int, np.ndarray, np.ndarray, float, float] | None,
    states: np.ndarray,
    desired: np.ndarray,
    steps: int,
    progress: "Callable[[int, int], None] | None" = None,
    report_every: int = 1,
) -> CompiledLoop:
    """The one run loop of simulate(): through :func:`simulate_steps` chunk by chunk, or per step.

    Args:
        controller: The controller at t₀ (its ``step_index`` is kept in step).
        engine: ``compiled_engine(controller)``; None: every step through ``controller.step``.
        path: The desired path (used for the steps run through ``controller.step``).
        spec: ``path_spec(path, m)``; None: every step through ``controller.step``.
        states: (K+1, width) array, row 0 = z(t₀); rows 1 … done are filled.
        desired: (K+1, m) array, row 0 = l_d(t₀); rows 1 … done are filled.
        steps: K.
        progress: Called as progress(k, K) whenever k reaches a multiple of ``report_every``,
            exactly like the per-step loop; the chunks end there. Without it the whole run is one
            compiled call.
        report_every: See ``progress``.
    """
    compiled = engine is not None and spec is not None
    h, dt = float(controller.gain), float(controller.dt)
    if compiled:
        kind, offset, basis, size, period = spec
        t = controller.time
        conventional = type(engine) is ConventionalEngine
        if not conventional:
            # Task first (a change of its row count reallocates the buffers), as engine.step does.
            engine._sync_task(controller, controller.task, t)
            engine._sync_limits(controller.limits, t)
            engine._sync_home(controller)
            engine.ibuf[K.I_LITERAL] = 0  # compiled_engine refused the literal solver
            engine._literal = False
        engine._disturb(controller, t)
        fbuf, ibuf = engine.fbuf, engine.ibuf
    step_times = np.empty(steps)
    clock = time.perf_counter
    failure = None
    k = 0
    loop_start = clock()
    while k < steps:
        count, status = 0, K.FALLBACK  # per step: every step through the controller
        if compiled:
            stop = min(steps, (k // report_every + 1) * report_every) if progress is not None else steps
            started = clock()
            count, status = simulate_steps(
                fbuf, ibuf, conventional, h, dt, kind, offset, basis, size, period, k, stop, states, desired
            )
        if count:
            step_times[k : k + count] = (clock() - started) / count
        controller.step_index += count
        k += count
        if status != K.OK:
            # Per step, a fallback (pinv/lstsq) or a divergence: this one step through the controller,
            # which does the fallback or raises the DivergenceError with its message (nothing committed).
            try:
                step_times[k] = step_and_record(controller, path, states, desired, k, dt)
            except DivergenceError as error:
                failure = str(error)
                break
            k += 1
        if progress is not None and k % report_every == 0:
            progress(k, steps)
    wall_s = clock() - loop_start
    return CompiledLoop(k, failure, wall_s, step_times[:k])


# ---- the continuous solution (10), ż = W⁺(z) ν(z, t) ------------------------------------------


@jit
def path_rate_point(kind, offset, basis, size, period, t, step, out, work):
    """l̇_d(t) by :func:`fltve_lab.run.reference.path_rate`'s central difference, same operations.

    [8 (l(t+δ) − l(t−δ)) − (l(t+2δ) − l(t−2δ))] / (12 δ); ``work`` holds 4 × m scratch.
    """
    m = out.shape[0]
    path_point(kind, offset, basis, size, period, t + step, work[0:m])
    path_point(kind, offset, basis, size, period, t - step, work[m : 2 * m])
    path_point(kind, offset, basis, size, period, t + 2 * step, work[2 * m : 3 * m])
    path_point(kind, offset, basis, size, period, t - 2 * step, work[3 * m : 4 * m])
    for d in range(m):
        near = work[d] - work[m + d]
        far = work[2 * m + d] - work[3 * m + d]
        out[d] = (8 * near - far) / (12 * step)


@jit
def continuous_rate_planar(
    lengths, z, t, kind, offset, basis, size, period, step, band, task, j, lam, home_gain, home, out, work
):
    """ż = W⁺(z) ν(z, t) of (10) for a planar arm and a constant band; returns a kernels status.

    With ``home_gain`` c > 0 (1/s): ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − home); 0; 0].

    The same kernels as the FLTVE step with ι = 1 and h = λ, which turns ν̃ into ν exactly as
    :class:`fltve_lab.run.reference.ContinuousSystem` does with its controller; l_d(t) by
    :func:`path_point` and l̇_d(t) by :func:`path_rate_point` (central difference of step δ).
    ``band`` is the engine's (centre, half width) block, ``task`` the j × (2n + 1) rows
    [A | B | d], ``work`` scratch of at least 14 + r n + (r + 2n) + 4n + 2 r² + r (r = 2 + j).
    On FALLBACK (pinv needed) ``out`` is untouched and the caller evaluates the numpy path.
    """
    target = work[0:2]
    target_rate = work[2:4]
    path_point(kind, offset, basis, size, period, t, target)
    path_rate_point(kind, offset, basis, size, period, t, step, target_rate, work[4:12])
    work = work[12:]
    n = lengths.shape[0]
    m = 2
    r = m + j
    q = z[:n]
    gamma = z[n : 2 * n]
    theta = z[2 * n : 3 * n]
    pos = work[0:2]
    at = 2
    c = work[at : at + r * n]
    at += r * n
    nu = work[at : at + r + 2 * n]
    at += r + 2 * n
    weight = work[at : at + n]
    v = work[at + n : at + 2 * n]
    cvec = work[at + 2 * n : at + 3 * n]
    at += 3 * n
    schur = work[at : at + r * r]
    eig = work[at + r * r : at + 2 * r * r]
    rhs = work[at + 2 * r * r : at + 2 * r * r + r]
    pull = work[at + 2 * r * r + r : at + 2 * r * r + r + n]
    K.planar_kinematics(lengths, q, pos, c)
    K.fltve_nu(n, m, j, q, gamma, theta, target, target_rate, pos, band, 0, task, lam, 1.0, c, nu)
    if home_gain != 0.0:
        K.home_pull_rhs(c, r, n, q, home, home_gain, nu, pull)
    status = K.structured_min_norm(c, r, n, gamma, theta, nu, out, weight, v, schur, eig, rhs, cvec)
    if status == K.OK and home_gain != 0.0:
        K.add_pull(out, pull, n)
    return status


def continuous_rate_function(system: "ContinuousSystem") -> "Callable[[float, np.ndarray], np.ndarray] | None":
    """A compiled ``rate(t, z)`` for a :class:`~fltve_lab.run.reference.ContinuousSystem`, or None.

    Covered: a planar arm, a :class:`~fltve_lab.model.limits.ConstantBand`, no task or a
    :class:`~fltve_lab.model.tasks.PostureTask`, the structured solver. It evaluates l_d and l̇_d
    with the operations of ``system.nu`` (``path.position``, :func:`fltve_lab.run.reference.path_rate`) and
    falls back to ``system.rate`` (the literal pinv) where the Schur complement does. The
    path must be one :func:`path_spec` knows (paper, circle).
    The result equals ``system.rate`` to rounding (the kernels agree with numpy to ~1e-15).
    """
    controller = system.controller
    kinematics = controller.kinematics
    if type(kinematics) is not PlanarArm or kinematics.task_dim != 2:
        return None
    if type(controller.limits) is not ConstantBand or controller.solver != "structured":
        return None
    if not (controller.task is None or type(controller.task) is PostureTask):
        return None
    n = kinematics.n_joints
    j = 0 if controller.task is None else 1
    r = 2 + j
    lengths = np.ascontiguousarray(kinematics.link_lengths, dtype=np.float64)
    band = np.zeros(4 * n)
    band[:n] = controller.limits.center
    band[n : 2 * n] = controller.limits.half_width
    task = np.zeros(j * (2 * n + 1))
    task[: j * n] = 1.0  # posture: A = 1ᵀ, B = 0, d = 0
    work = np.zeros(14 + r * n + r + 2 * n + 4 * n + 2 * r * r + r)
    lam = float(controller.gain)
    home_gain = float(controller.home_gain)
    home = np.ascontiguousarray(controller.home, dtype=np.float64)
    spec = path_spec(system.path, 2)
    if spec is None:
        return None
    kind, offset, basis, size, period = spec

    def rate(t: float, z: np.ndarray) -> np.ndarray:
        out = np.empty(3 * n)
        status = continuous_rate_planar(
            lengths, np.ascontiguousarray(z, dtype=np.float64), float(t), kind, offset, basis, size, period,
            RATE_STEP, band, task, j, lam, home_gain, home, out, work,
        )
        if status != K.OK:
            return system.rate(t, z)
        return out

    return rate
