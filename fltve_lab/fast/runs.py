"""Whole FLTVE runs compiled end to end, in parallel over configurations (numba ``prange``).

One configuration is a planar arm at q(t₀) with a constant band q(t₀) ± w, the posture task on
or off, a sampling gap ι, a gain h, and the paper's path or a circle through f(q(t₀)). The run is
exactly :func:`fltve_lab.simulate.simulate` of the same :class:`~fltve_lab.simulate.RunConfig`
(same kernels as the controller's fast step, same start-up, same divergence checks, the metrics
of :func:`~fltve_lab.simulate.compute_metrics`), without storing the traces: the errors of the
last half are kept for the median, everything else is a running max.

The rare pinv fallback runs inside the kernel through numba's ``np.linalg.pinv`` (LAPACK gesdd
like numpy's, same 1e-15 cutoff).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fltve_lab.fast import kernels as K
from fltve_lab.fast._jit import jit

__all__ = ["PATH_PAPER", "PATH_CIRCLE", "OUT_FIELDS", "sweep_planar_fltve"]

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
)
"""Columns of the ``out`` array of :func:`sweep_planar_fltve` (status: a kernels status code)."""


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
def run_planar_fltve(lengths, q0, slack0, dt, gain, half_width, posture, steps, path_kind, path_params, coef, euler_steps, out):
    """One configuration; writes the :data:`OUT_FIELDS` into ``out`` (length 8)."""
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
    for k in range(steps):
        _path(path_kind, path_params, k * dt, target)
        q = hist[:n]
        K.planar_kinematics(lengths, q, pos, c)
        if k > 0:
            error = math.sqrt((pos[0] - target[0]) ** 2 + (pos[1] - target[1]) ** 2)
            if k - 1 >= tail_start:
                tail[k - 1 - tail_start] = error
                steady_max = max(steady_max, error)
        K.backward_difference(target, samples, count, dt, rate)
        K.fltve_nu(n, m, j, q, hist[n : 2 * n], hist[2 * n : 3 * n], target, rate, pos, band, 0, task, gain, dt, c, nu)
        solved = K.structured_min_norm(c, r, n, hist[n : 2 * n], hist[2 * n : 3 * n], nu, inc, weight, v, schur, eig, rhs, cvec)
        if solved == K.FALLBACK:
            fallbacks += 1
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
            solved = K.OK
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
        violation, drift = _observe(hist[:n], center, half, q_sum0)
        worst_violation = max(worst_violation, violation)
        worst_drift = max(worst_drift, drift)
    # the error after the last committed step: f(q(t_done)) − l_d(t_done)
    if done > 0:
        _path(path_kind, path_params, done * dt, target)
        K.planar_kinematics(lengths, hist[:n], pos, c)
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


@jit(parallel=True)
def sweep_planar_fltve(lengths, q0, slack0, configs, steps, path_kind, path_params, coef, euler_steps, out):
    """All configurations in parallel: ``configs`` rows are (ι, h, half width rad, posture 0/1).

    ``steps`` (int64 per row) is K = round(T/ι); ``out`` rows receive :data:`OUT_FIELDS`.
    """
    for index in numba.prange(configs.shape[0]):
        run_planar_fltve(
            lengths, q0, slack0, configs[index, 0], configs[index, 1], configs[index, 2], configs[index, 3] > 0.5,
            steps[index], path_kind, path_params, coef, euler_steps, out[index],
        )
