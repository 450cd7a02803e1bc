"""Minimum-norm solves of a step: ż = W⁺ν̃ by the Schur complement (18), J⁺ρ (19), and the literal pinv.

The maths of the structured solve is in :mod:`fltve_lab.model.solvers`: the slack rows of W are
diagonal, so W⁺ν̃ reduces to per-joint 2 × 2 blocks M_i (weights w_i, v_i) and the
(m + j) × (m + j) Schur complement S = C diag(w) Cᵀ with C = [J; A]. Each kernel reads C and ν̃
from a :class:`~fltve_lab.numerics.state.StepState` and uses its scratch fields.
"""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.numerics._jit import jit
from fltve_lab.numerics.small_matrices import (
    certainly_well_conditioned,
    condition_ratio,
    lu_solve_inplace,
    symmetric_condition,
    symmetric_extremes,
)
from fltve_lab.numerics.status import FALLBACK, OK, SCHUR_CONDITION_LIMIT, SINGULAR, W_EIGEN_FLOOR

__all__ = ["structured_min_norm", "min_norm_rows", "pinv_increment", "subtract_rows_product", "transposed_product"]


@jit(inline="always")
def subtract_rows_product(c, rows, n, x, minuend, out):
    """out_a = minuend_a − Σ_i C[a, i] x_i for a < ``rows`` (C flat ``rows`` × n; ``out`` may be ``minuend``)."""
    for a in range(rows):
        acc = 0.0
        for i in range(n):
            acc += c[a * n + i] * x[i]
        out[a] = minuend[a] - acc


@jit(inline="always")
def transposed_product(c, rows, n, y, out):
    """out = Cᵀ y (C flat ``rows`` × n): the joint rates of the constraint rows' multipliers y."""
    for i in range(n):
        acc = 0.0
        for a in range(rows):
            acc += c[a * n + i] * y[a]
        out[i] = acc


@jit
def structured_min_norm(state, gamma, theta, out):
    """ż = W⁺ν̃ for C = ``state.constraint_rows`` (r × n, r = m + j) and ν̃ = ``state.nu`` = [ν_C; ν⁺; ν⁻].

    Args:
        state: The :class:`~fltve_lab.numerics.state.StepState` (C, ν̃, scratch).
        gamma: γ (slack_upper) at z_k, shape (n,).
        theta: θ (slack_lower) at z_k, shape (n,).
        out: Receives ż = [q̇; γ̇; θ̇] (3n) on OK.

    Returns:
        FALLBACK (``out`` untouched) when a joint has det M_i ≤ 1e-300 (both slacks at zero), S is
        not finite, cond(S) > 1e6 or undefined, or W is numerically rank deficient at its own
        scale: min(λ_min(S), min_i λ_min(M_i)) < 1e-12 ‖W‖_F²; SINGULAR on an exactly zero LU
        pivot; OK otherwise.
    """
    n = state.n
    r = state.m + state.j
    c = state.constraint_rows
    nu = state.nu
    weight = state.weight
    v = state.v
    schur = state.schur
    rhs = state.rhs
    cvec = state.constraint_dual
    frobenius2 = 2.0 * n
    block_floor = math.inf
    for i in range(n):
        g2 = gamma[i] * gamma[i]
        t2 = theta[i] * theta[i]
        det = 4.0 * g2 + 4.0 * t2 + 16.0 * g2 * t2
        if det <= 1e-300:
            return FALLBACK
        frobenius2 += 4.0 * (g2 + t2)
        spread = 2.0 * (g2 - t2)
        block_floor = min(block_floor, det / (1.0 + 2.0 * (g2 + t2) + math.sqrt(spread * spread + 1.0)))
        weight[i] = 16.0 * g2 * t2 / det
        v[i] = 4.0 * (t2 * nu[r + i] - g2 * nu[r + n + i]) / det
    for a in range(r * n):
        frobenius2 += c[a] * c[a]
    for a in range(r):
        for b in range(r):
            acc = 0.0
            for i in range(n):
                acc += (c[a * n + i] * weight[i]) * c[b * n + i]
            if not math.isfinite(acc):
                return FALLBACK
            schur[a * r + b] = acc
    floor = W_EIGEN_FLOOR * frobenius2
    if not block_floor >= floor:
        return FALLBACK
    # The exact extremes only where the cheap bounds cannot decide (same decision either way).
    if not certainly_well_conditioned(schur, r, floor):
        largest, smallest = symmetric_extremes(schur, r, state.eigen_work)
        if not condition_ratio(largest, smallest) <= SCHUR_CONDITION_LIMIT:
            return FALLBACK
        if not smallest >= floor:
            return FALLBACK
    subtract_rows_product(c, r, n, v, nu, rhs)  # ν_C − C v
    if not lu_solve_inplace(schur, r, rhs):
        return SINGULAR
    transposed_product(c, r, n, rhs, cvec)
    for i in range(n):
        g2 = gamma[i] * gamma[i]
        t2 = theta[i] * theta[i]
        det = 4.0 * g2 + 4.0 * t2 + 16.0 * g2 * t2
        ci = cvec[i]
        nu_u = nu[r + i]
        nu_l = nu[r + n + i]
        y_upper = ((1.0 + 4.0 * t2) * (nu_u - ci) + (nu_l + ci)) / det
        y_lower = ((nu_u - ci) + (1.0 + 4.0 * g2) * (nu_l + ci)) / det
        out[i] = weight[i] * ci + v[i]
        out[n + i] = 2.0 * gamma[i] * y_upper
        out[2 * n + i] = 2.0 * theta[i] * y_lower
    return OK


@jit
def min_norm_rows(state):
    """ι q̇ = J⁺ρ of (19) into ``state.increment``: Jᵀ (J Jᵀ)⁻¹ ρ, lstsq's minimum-norm solution.

    J is ``state.constraint_rows`` (m × n, full row rank), ρ the first m entries of ``state.nu``.
    Returns FALLBACK when cond(J Jᵀ) > 1e6 or undefined (the caller then uses numpy's lstsq),
    SINGULAR on a zero pivot, OK otherwise.
    """
    m = state.m
    n = state.n
    jac = state.constraint_rows
    schur = state.schur
    rhs = state.rhs
    out = state.increment
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for i in range(n):
                acc += jac[a * n + i] * jac[b * n + i]
            if not math.isfinite(acc):
                return FALLBACK
            schur[a * m + b] = acc
    if not certainly_well_conditioned(schur, m, 0.0):  # cheap bounds first, same decision
        cond = symmetric_condition(schur, m, state.eigen_work)
        if not cond <= SCHUR_CONDITION_LIMIT:
            return FALLBACK
    for a in range(m):
        rhs[a] = state.nu[a]
    if not lu_solve_inplace(schur, m, rhs):
        return SINGULAR
    transposed_product(jac, m, n, rhs, out)
    return OK


@jit
def pinv_increment(state):
    """ι ż = W⁺ν̃ into ``state.increment`` by numba's ``np.linalg.pinv`` (LAPACK gesdd like numpy, same 1e-15 cutoff).

    W = [C, 0, 0; I, 2 diag(γ), 0; −I, 0, 2 diag(θ)] of (9) at z_k (row 0 of ``state.history``).
    The compiled loops use it where the structured solve falls back; a function of its own, so the
    loop holds no allocation or LAPACK call on its hot path (measured ~0.2 µs per step cheaper).
    """
    n = state.n
    r = state.m + state.j
    c = state.constraint_rows
    hist = state.history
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
    solution = np.linalg.pinv(w) @ state.nu
    for i in range(width):
        state.increment[i] = solution[i]
