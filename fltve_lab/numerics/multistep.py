"""The multistep formula z_{k+1} = b ι ż_k + Σ a_i z_{k−i}, its divergence checks, the history and l̇_d.

Kernels on a :class:`~fltve_lab.numerics.state.StepState`: :func:`commit` is the end of every step
(the update, the checks of :data:`~fltve_lab.numerics.status.EXPLOSION_LIMIT` and
:data:`~fltve_lab.numerics.status.MAX_STEP_CHANGE`, then the shift of the history and of the path
samples); :func:`backward_difference` is the estimate of l̇_d(t_k) the step uses.
"""

from __future__ import annotations

import math

from fltve_lab.numerics._jit import jit
from fltve_lab.numerics.status import EXPLODED, EXPLOSION_LIMIT, JUMPED, MAX_STEP_CHANGE, NONFINITE, OK

__all__ = ["backward_difference", "multistep_update", "shift_history", "commit"]


@jit(inline="always")
def backward_difference(target, samples, count, dt, rate):
    """l̇_d(t_k) from l_d(t_k) = ``target`` and ``count`` past samples, as BackwardDifference.

    ``samples`` is 3 × m flat (l_d(t_{k−1}), l_d(t_{k−2}), l_d(t_{k−3})). count = 0: 0 (the path
    starts at rest); 1, 2: first/second-order backward differences; 3: the paper's
    (11/6 l_k − 3 l_{k−1} + 3/2 l_{k−2} − 1/3 l_{k−3}) / ι (``dt`` = ι, seconds).
    """
    m = target.shape[0]
    for d in range(m):
        if count == 0:
            rate[d] = 0.0
        elif count == 1:
            rate[d] = (1.0 * target[d] + -1.0 * samples[d]) / dt
        elif count == 2:
            rate[d] = (1.5 * target[d] + -2.0 * samples[d] + 0.5 * samples[m + d]) / dt
        else:
            rate[d] = (
                (11.0 / 6.0) * target[d]
                + -3.0 * samples[d]
                + 1.5 * samples[m + d]
                + (-1.0 / 3.0) * samples[2 * m + d]
            ) / dt


@jit(inline="always")
def multistep_update(hist, width, increment, coef, n_past, new):
    """z_{k+1} = b ι ż_k + Σ_i a_i z_{k−i} into ``new`` (numpy's order: b·inc, then += a_i z_{k−i}).

    ``hist`` is p × width flat, row 0 = z_k; ``coef`` = (b, a_0, …). Returns OK, NONFINITE,
    EXPLODED (an entry beyond EXPLOSION_LIMIT) or JUMPED (an entry moved by more than
    MAX_STEP_CHANGE from z_k), checked in that order.
    """
    b = coef[0]
    for i in range(width):
        new[i] = b * increment[i]
    for s in range(n_past):
        a = coef[1 + s]
        # A row view, indexed by the loop's own i: numba drops its negative-index test (which a
        # computed index s · width + i keeps), so the loop vectorises.
        past = hist[s * width : (s + 1) * width]
        for i in range(width):
            new[i] += a * past[i]
    biggest = 0.0
    for i in range(width):
        value = new[i]
        if not math.isfinite(value):
            return NONFINITE
        biggest = max(biggest, abs(value))
    if biggest > EXPLOSION_LIMIT:
        return EXPLODED
    for i in range(width):
        if abs(new[i] - hist[i]) > MAX_STEP_CHANGE:
            return JUMPED
    return OK


@jit(inline="always")
def shift_history(hist, width, p, new, samples, m, target):
    """z_{k+1} becomes row 0 of the history, l_d(t_k) the newest path sample."""
    for s in range(p - 1, 0, -1):
        row = hist[s * width : (s + 1) * width]  # row views: see multistep_update
        above = hist[(s - 1) * width : s * width]
        for i in range(width):
            row[i] = above[i]
    for i in range(width):
        hist[i] = new[i]
    for s in range(2, 0, -1):
        for d in range(m):
            samples[s * m + d] = samples[(s - 1) * m + d]
    for d in range(m):
        samples[d] = target[d]


@jit(inline="always")
def commit(state, target):
    """The multistep update with ι ż_k in ``state.increment``, the checks, then the commit.

    The first ``state.euler_steps`` steps use Euler (1, 1). Returns OK (history shifted, l_d(t_k)
    stored, k advanced), or NONFINITE, EXPLODED or JUMPED with nothing but ``state.candidate``
    (the rejected z_{k+1}) changed.
    """
    k = state.step_count
    euler = k < state.euler_steps
    hist = state.history
    candidate = state.candidate
    coefficients = state.euler_coefficients if euler else state.coefficients
    status = multistep_update(hist, state.width, state.increment, coefficients, 1 if euler else state.p, candidate)
    if status != OK:
        return status
    shift_history(hist, state.width, state.p, candidate, state.samples, state.m, target)
    state.sample_count = min(state.sample_count + 1, 3)
    state.step_count = k + 1
    return OK
