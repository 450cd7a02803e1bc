"""Small dense symmetric matrices: extreme eigenvalues, condition number, LU solve (numba kernels).

The matrices are the (m + j) × (m + j) Schur complement S = C diag(w) Cᵀ of the structured
solver (:mod:`fltve_lab.numerics.min_norm`) and J Jᵀ of the conventional step (19), r ≤ a few
rows. They are flat row-major 1-D arrays (M[a, b] is ``s[a * r + b]``): slicing a 1-D array is
free in numba, while a reshape costs ~25 ns, which matters at ~1 µs per step.
"""

from __future__ import annotations

import math

from fltve_lab.numerics._jit import jit
from fltve_lab.numerics.status import SCHUR_CONDITION_LIMIT

__all__ = ["symmetric_extremes", "symmetric_condition", "certainly_well_conditioned", "lu_solve_inplace", "condition_ratio"]


@jit
def _jacobi_extremes(s, r, work):
    """Extreme |λ| of a symmetric r × r matrix by cyclic Jacobi rotations (``work``: r × r scratch)."""
    for a in range(r * r):
        work[a] = s[a]
    for _sweep in range(60):
        scale = 0.0
        off = 0.0
        for a in range(r):
            scale = max(scale, abs(work[a * r + a]))
            for b in range(a + 1, r):
                off = max(off, abs(work[a * r + b]))
        # Off-diagonal below 1e-18 of the largest diagonal: the eigenvalues are exact to far
        # better than the relative resolution the condition test needs.
        if off <= 1e-18 * scale or off == 0.0:
            break
        for p in range(r - 1):
            for q in range(p + 1, r):
                apq = work[p * r + q]
                if apq == 0.0:
                    continue
                app = work[p * r + p]
                aqq = work[q * r + q]
                tau = (aqq - app) / (2.0 * apq)
                if abs(tau) > 1e150:
                    t = 0.5 / tau
                else:
                    t = (1.0 if tau >= 0.0 else -1.0) / (abs(tau) + math.sqrt(1.0 + tau * tau))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = t * c
                for k in range(r):
                    if k != p and k != q:
                        akp = work[k * r + p]
                        akq = work[k * r + q]
                        work[k * r + p] = c * akp - sn * akq
                        work[p * r + k] = work[k * r + p]
                        work[k * r + q] = sn * akp + c * akq
                        work[q * r + k] = work[k * r + q]
                work[p * r + p] = app - t * apq
                work[q * r + q] = aqq + t * apq
                work[p * r + q] = 0.0
                work[q * r + p] = 0.0
    largest = 0.0
    smallest = math.inf
    for a in range(r):
        value = abs(work[a * r + a])
        largest = max(largest, value)
        smallest = min(smallest, value)
    return largest, smallest


@jit(inline="always")
def _symmetric2(s):
    """(S₀₀, S₀₁, S₁₁) of a 2 × 2 flat matrix, the off-diagonal averaged (S is symmetric up to rounding)."""
    return s[0], 0.5 * (s[1] + s[2]), s[3]


@jit(inline="always")
def _symmetric3(s):
    """(S₀₀, S₁₁, S₂₂, S₀₁, S₁₂, S₀₂) of a 3 × 3 flat matrix, the off-diagonals averaged."""
    return s[0], s[4], s[8], 0.5 * (s[1] + s[3]), 0.5 * (s[5] + s[7]), 0.5 * (s[2] + s[6])


@jit(inline="always")
def condition_ratio(largest, smallest):
    """largest / smallest as ``np.linalg.cond`` reports it: nan for a zero matrix, inf when singular."""
    if not largest > 0.0:
        return math.nan  # s = 0: numpy's cond is 0/0 as well
    if smallest == 0.0:
        return math.inf
    return largest / smallest


@jit
def symmetric_extremes(s, r, work):
    """Largest and smallest |λ| of a symmetric r × r matrix (flat), i.e. its extreme singular values.

    r ≤ 3 in closed form (the trigonometric solution of the characteristic cubic, ~0.1 µs); r > 3,
    and r = 3 results whose ratio is within a factor 10 of the 1e6 condition limit (where the
    closed form can lose digits for clustered eigenvalues), by cyclic Jacobi. ``work`` (r × r)
    is scratch. The ratio is ``np.linalg.cond`` of a symmetric matrix.
    """
    if r == 1:
        return abs(s[0]), abs(s[0])
    if r == 2:
        a, b, d = _symmetric2(s)
        half_trace = 0.5 * (a + d)
        radius = math.sqrt(0.25 * (a - d) * (a - d) + b * b)
        big = half_trace + radius if half_trace >= 0.0 else half_trace - radius
        if big == 0.0:
            return 0.0, 0.0
        # the small root from the determinant, not from a cancelling difference
        return abs(big), abs((a * d - b * b) / big)
    if r == 3:
        a, b, c, d, e, f = _symmetric3(s)
        off = d * d + e * e + f * f
        if off == 0.0:
            l1 = a
            l2 = b
            l3 = c
        else:
            mean = (a + b + c) / 3.0
            aa = a - mean
            bb = b - mean
            cc = c - mean
            spread = math.sqrt((aa * aa + bb * bb + cc * cc + 2.0 * off) / 6.0)
            aa /= spread
            bb /= spread
            cc /= spread
            dd = d / spread
            ee = e / spread
            ff = f / spread
            half_det = 0.5 * (aa * (bb * cc - ee * ee) - dd * (dd * cc - ee * ff) + ff * (dd * ee - bb * ff))
            half_det = min(1.0, max(-1.0, half_det))
            angle = math.acos(half_det) / 3.0
            l1 = mean + 2.0 * spread * math.cos(angle)
            l3 = mean + 2.0 * spread * math.cos(angle + 2.0 * math.pi / 3.0)
            l2 = 3.0 * mean - l1 - l3
        largest = max(abs(l1), max(abs(l2), abs(l3)))
        smallest = min(abs(l1), min(abs(l2), abs(l3)))
        if not (0.1 * SCHUR_CONDITION_LIMIT * smallest < largest < 10.0 * SCHUR_CONDITION_LIMIT * smallest):
            return largest, smallest
    return _jacobi_extremes(s, r, work)


@jit(inline="always")
def certainly_well_conditioned(s, r, floor):
    """True only if the PSD matrix S (r ≤ 3, flat) surely has cond(S) ≤ limit/2 and λ_min ≥ 2 floor.

    A cheap pre-test before :func:`symmetric_extremes` (~0.15 µs): from the trace T and the
    determinant D of a positive semi-definite S, λ_max ≤ T and λ_min ≥ D/T (r = 2) or
    ≥ 4D/T² (r = 3, since λ₁λ₂ ≤ (T/2)²), so cond ≤ T²/D or T³/(4D). When these bounds pass
    with a factor 2 to spare (D's rounding error is ~ε·cond relative, far below that) the exact
    test passes too and gives the same decision; False means "compute the exact extremes", never
    "fall back". S = C diag(w) Cᵀ with w ≥ 0 is PSD by construction.
    """
    if r == 2:
        a, b, d = _symmetric2(s)
        trace = a + d
        det = a * d - b * b
        if not (det > 0.0 and trace > 0.0):
            return False
        return trace * trace <= 0.5 * SCHUR_CONDITION_LIMIT * det and det >= 2.0 * floor * trace
    if r == 3:
        a, b, c, d, e, f = _symmetric3(s)
        trace = a + b + c
        det = a * (b * c - e * e) - d * (d * c - e * f) + f * (d * e - b * f)
        if not (det > 0.0 and trace > 0.0):
            return False
        t2 = trace * trace
        return t2 * trace <= 2.0 * SCHUR_CONDITION_LIMIT * det and 4.0 * det >= 2.0 * floor * t2
    return False


@jit
def symmetric_condition(s, r, work):
    """2-norm condition number max|λ| / min|λ| of a symmetric matrix, like ``np.linalg.cond``.

    inf when singular, nan when s = 0 (as numpy).
    """
    largest, smallest = symmetric_extremes(s, r, work)
    return condition_ratio(largest, smallest)


@jit(inline="always")
def lu_solve_inplace(s, r, rhs):
    """Solve S x = rhs (S r × r flat) by LU with partial pivoting, as LAPACK gesv; x overwrites rhs.

    Returns False on an exactly zero pivot (where numpy raises LinAlgError "Singular matrix").
    """
    for k in range(r):
        pivot = k
        best = abs(s[k * r + k])
        for i in range(k + 1, r):
            if abs(s[i * r + k]) > best:
                best = abs(s[i * r + k])
                pivot = i
        if best == 0.0:
            return False
        if pivot != k:
            for jj in range(r):
                tmp = s[k * r + jj]
                s[k * r + jj] = s[pivot * r + jj]
                s[pivot * r + jj] = tmp
            tmp = rhs[k]
            rhs[k] = rhs[pivot]
            rhs[pivot] = tmp
        for i in range(k + 1, r):
            factor = s[i * r + k] / s[k * r + k]
            for jj in range(k + 1, r):
                s[i * r + jj] -= factor * s[k * r + jj]
            rhs[i] -= factor * rhs[k]
    for k in range(r - 1, -1, -1):
        acc = rhs[k]
        for jj in range(k + 1, r):
            acc -= s[k * r + jj] * rhs[jj]
        rhs[k] = acc / s[k * r + k]
    return True
