"""numba kernels of one FLTVE (18) / conventional (19) step, all in place on flat buffers.

Why flat buffers: on this machine numba's dispatcher costs about 0.2 µs per array argument, so a
step that passed its two dozen arrays separately would spend more time being called than
computing. Each controller therefore owns one float64 buffer ``fbuf`` and one int64 buffer
``ibuf``; ``ibuf`` holds the sizes and the offsets of every block of ``fbuf`` (slots ``I_*``
below) and the kernels cut views out of ``fbuf`` (views, never copies: no allocation per step).

These kernels are the only implementation of the step; the tests compare them with the literal,
as-printed W⁺ν of (9) (:func:`fltve_lab.model.solvers.min_norm_pinv`). fastmath is off so that the
rounding is the same on every machine and in every loop (a step, a run, a sweep).

Status codes returned by the step kernels (the Python side raises the package exceptions):

* ``OK``: the step was committed (history shifted, path sample pushed, counter advanced);
* ``FALLBACK``: the Schur complement S is ill-conditioned or a joint has both slacks at zero;
  C, ν̃ are left in the buffer for the literal pseudo-inverse, nothing was committed;
* ``NONFINITE`` / ``EXPLODED`` / ``JUMPED``: the new state failed the divergence checks of
  :meth:`fltve_lab.control.controllers.MultistepController.step` (non-finite; an entry beyond 1e4; an entry moved by more
  than π in one step), nothing committed;
* ``SINGULAR``: LU met an exactly zero pivot (numpy's ``solve`` would raise LinAlgError);
* ``BAD_TARGET``: the desired point is not finite.
"""

from __future__ import annotations

import math

import numpy as np

from fltve_lab.fast._jit import jit

OK = 0
FALLBACK = 1
NONFINITE = 2
EXPLODED = 3
SINGULAR = 4
BAD_TARGET = 5
JUMPED = 6

SCHUR_CONDITION_LIMIT = 1e6  # the one definition (fltve_lab.model.solvers explains and re-exports it)
W_EIGEN_FLOOR = 1e-12  # the one definition (fltve_lab.model.solvers explains and re-exports it)
EXPLOSION_LIMIT = 1e4  # the one definition (fltve_lab.control.controllers re-exports it)
MAX_STEP_CHANGE = math.pi  # the one definition (fltve_lab.control.controllers re-exports it)

# ---- ibuf slots -------------------------------------------------------------------------
I_N = 0  # joints n
I_M = 1  # tracked axes m
I_J = 2  # task rows j (0: layer 4 off)
I_P = 3  # history rows p (formula steps)
I_NSAMP = 4  # path samples stored for the backward difference (0..3)
I_BAND_MODE = 5  # 0: band block holds (centre, half width), constant; 1: (q⁻, q⁺, q̇⁻, q̇⁺)
I_EULER_STEPS = 6  # the first this many steps use Euler (startup "euler": p − 1; "rest": 0)
I_K = 7  # steps committed so far, k
I_WIDTH = 8  # state width: 3n (FLTVE) or n (conventional)
I_PCOEF = 9  # number of past coefficients of the formula
# offsets into fbuf
O_HIST = 10  # p × width, row 0 = z_k
O_SAMP = 11  # 3 × m, l_d(t_{k−1}), l_d(t_{k−2}), l_d(t_{k−3})
O_COEF = 12  # b, a_0 … a_{p−1}
O_COEF_EULER = 13  # 1, 1
O_BAND = 14  # 4 × n
O_TASK = 15  # j × (2n + 1): A | B | d
O_LEN = 16  # link lengths (planar arm)
O_C = 17  # r × n, C = [J; A]
O_NU = 18  # r + 2n, ν̃
O_INC = 19  # width, ι ż_k
O_NEW = 20  # width, z_{k+1} candidate
O_W = 21  # n, weights w_i
O_V = 22  # n, v_i
O_S = 23  # r × r Schur complement (LU in place)
O_A = 24  # r × r copy for the eigenvalues
O_RHS = 25  # r
O_CV = 26  # n, Cᵀ y_C
O_RATE = 27  # m, l̇_d estimate
O_POS = 28  # m, f(q)
O_QHAT = 29  # n, measured joints q̂ = q + noise (used for f, J and the ν̃ rows when I_DISTURB & 1)
O_WNU = 30  # r + 2n, disturbance w on ν (ν̃ += ι w when I_DISTURB & 2)
I_DISTURB = 31  # bit 0: measurement noise, bit 1: ν disturbance (fltve_lab.model.disturbances)
O_HOME = 32  # n + 1: home gain c (1/s), then the home posture q(t₀) (FLTVE's repeatable variant)
O_PULL = 33  # n, p = −c ι (q − q(t₀)), the joint block of ι ż_b (0 when c = 0)
I_LITERAL = 34  # 1: FLTVE's increment is the literal pinv of W every step (solver="pinv"): FALLBACK after ν̃
I_SIZE = 35


# ---- building blocks ----------------------------------------------------------------------
# Matrices are flat row-major 1-D arrays (M[a, b] is m[a * cols + b]): slicing a 1-D buffer is
# free in numba, while a reshape costs ~25 ns, which matters at ~1 µs per step.


@jit
def planar_kinematics(lengths, q, pos, c):
    """f(q) and J(q) of the planar arm, as :meth:`PlanarArm.position_and_jacobian`.

    φ_i = Σ_{j≤i} q_j (a running sum, like ``np.cumsum``); J[0, j] = −Σ_{i≥j} l_i sin φ_i,
    J[1, j] = Σ_{i≥j} l_i cos φ_i (tail sums from the tip, like the reversed cumsum); f is the
    tail sum at the base. Writes f into ``pos`` and J into the first 2n entries of ``c``.
    """
    n = q.shape[0]
    phi = 0.0
    for i in range(n):
        phi += q[i]
        c[n + i] = lengths[i] * math.cos(phi)
        c[i] = lengths[i] * math.sin(phi)
    sx = 0.0
    sy = 0.0
    for i in range(n - 1, -1, -1):
        sx += c[n + i]
        sy += c[i]
        c[n + i] = sx
        c[i] = -sy
    pos[0] = sx
    pos[1] = sy


@jit
def backward_difference(target, samples, count, dt, rate):
    """l̇_d(t_k) from l_d(t_k) = ``target`` and ``count`` past samples, as BackwardDifference.

    ``samples`` is 3 × m flat (l_d(t_{k−1}), l_d(t_{k−2}), l_d(t_{k−3})). count = 0: 0 (the path
    starts at rest); 1, 2: first/second-order backward differences; 3: the paper's
    (11/6 l_k − 3 l_{k−1} + 3/2 l_{k−2} − 1/3 l_{k−3}) / ι.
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


@jit
def _jacobi_extremes(s, r, work):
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
def _ratio(largest, smallest):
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
        a = s[0]
        b = 0.5 * (s[1] + s[2])
        d = s[3]
        half_trace = 0.5 * (a + d)
        radius = math.sqrt(0.25 * (a - d) * (a - d) + b * b)
        big = half_trace + radius if half_trace >= 0.0 else half_trace - radius
        if big == 0.0:
            return 0.0, 0.0
        # the small root from the determinant, not from a cancelling difference
        return abs(big), abs((a * d - b * b) / big)
    if r == 3:
        a = s[0]
        b = s[4]
        c = s[8]
        d = 0.5 * (s[1] + s[3])
        e = 0.5 * (s[5] + s[7])
        f = 0.5 * (s[2] + s[6])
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


@jit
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
        a = s[0]
        b = 0.5 * (s[1] + s[2])
        d = s[3]
        trace = a + d
        det = a * d - b * b
        if not (det > 0.0 and trace > 0.0):
            return False
        return trace * trace <= 0.5 * SCHUR_CONDITION_LIMIT * det and det >= 2.0 * floor * trace
    if r == 3:
        a = s[0]
        b = s[4]
        c = s[8]
        d = 0.5 * (s[1] + s[3])
        e = 0.5 * (s[5] + s[7])
        f = 0.5 * (s[2] + s[6])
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
    return _ratio(largest, smallest)


@jit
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


@jit
def structured_min_norm(c, r, n, gamma, theta, nu, out, weight, v, schur, eig, rhs, cvec):
    """ż = W⁺ν̃ by the Schur complement (the maths: :mod:`fltve_lab.model.solvers`).

    C = [J; A] is r × n flat, ν̃ = [ν_C; ν⁺; ν⁻]. Returns
    FALLBACK (``out`` untouched) when a joint has det M_i ≤ 1e-300 (both slacks at zero), S is
    not finite, or cond(S) > 1e6 or undefined; SINGULAR on an exactly zero LU pivot; OK with
    ż = [q̇; γ̇; θ̇] (3n) in ``out`` otherwise. Also FALLBACK when W is numerically rank
    deficient at its own scale: min(λ_min(S), min_i λ_min(M_i)) < 1e-12 ‖W‖_F².
    """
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
        largest, smallest = symmetric_extremes(schur, r, eig)
        if not _ratio(largest, smallest) <= SCHUR_CONDITION_LIMIT:
            return FALLBACK
        if not smallest >= floor:
            return FALLBACK
    for a in range(r):
        acc = 0.0
        for i in range(n):
            acc += c[a * n + i] * v[i]
        rhs[a] = nu[a] - acc
    if not lu_solve_inplace(schur, r, rhs):
        return SINGULAR
    for i in range(n):
        acc = 0.0
        for a in range(r):
            acc += c[a * n + i] * rhs[a]
        cvec[i] = acc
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
def min_norm_rows(jac, m, n, rho, out, schur, eig, rhs):
    """x = J⁺ρ for J (m × n flat) of full row rank: x = Jᵀ (J Jᵀ)⁻¹ ρ, lstsq's minimum-norm solution.

    Returns FALLBACK when cond(J Jᵀ) > 1e6 or undefined (the caller then uses numpy's lstsq),
    SINGULAR on a zero pivot, OK otherwise.
    """
    for a in range(m):
        for b in range(m):
            acc = 0.0
            for i in range(n):
                acc += jac[a * n + i] * jac[b * n + i]
            if not math.isfinite(acc):
                return FALLBACK
            schur[a * m + b] = acc
    if not certainly_well_conditioned(schur, m, 0.0):  # cheap bounds first, same decision
        cond = symmetric_condition(schur, m, eig)
        if not cond <= SCHUR_CONDITION_LIMIT:
            return FALLBACK
    for a in range(m):
        rhs[a] = rho[a]
    if not lu_solve_inplace(schur, m, rhs):
        return SINGULAR
    for i in range(n):
        acc = 0.0
        for a in range(m):
            acc += jac[a * n + i] * rhs[a]
        out[i] = acc
    return OK


@jit
def fltve_nu(n, m, j, q, gamma, theta, target, rate, pos, band, band_mode, task, h, dt, c, nu):
    """ν̃ of (18) at z_k (J already in the first m rows of C), and the task rows A of C.

    band (4 × n flat): mode 0 (centre, half width) of a constant band, so q∓ = centre ∓ half and
    q̇∓ = 0 exactly as ConstantBand computes them; mode 1 (q⁻, q⁺, q̇⁻, q̇⁺). task is j × (2n + 1)
    flat rows [A | B | d]. Row order of ν̃: tracking, task, upper, lower (as ``assemble_w``).
    """
    r = m + j
    for a in range(m):
        nu[a] = dt * rate[a] - h * (pos[a] - target[a])
    stride = 2 * n + 1
    for row in range(j):
        acc = 0.0
        for i in range(n):
            c[(m + row) * n + i] = task[row * stride + i]
            acc += task[row * stride + n + i] * q[i]
        nu[m + row] = dt * (task[row * stride + 2 * n] - acc)
    for i in range(n):
        if band_mode == 0:
            lower = band[i] - band[n + i]
            upper = band[i] + band[n + i]
            lower_rate = 0.0
            upper_rate = 0.0
        else:
            lower = band[i]
            upper = band[n + i]
            lower_rate = band[2 * n + i]
            upper_rate = band[3 * n + i]
        nu[r + i] = dt * upper_rate - h * (q[i] - upper + gamma[i] * gamma[i])
        nu[r + n + i] = -dt * lower_rate - h * (theta[i] * theta[i] - q[i] + lower)


@jit
def home_pull_rhs(c, r, n, q, home, rate, nu, pull):
    """The repeatable variant's right-hand side, as :func:`fltve_lab.model.solvers.nearest_solution`.

    p = −rate (q − home) into ``pull`` (rate = c ι for (18), c for (10)), and ν̃ − W [p; 0; 0]
    = [ν_C − C p; ν⁺ − p; ν⁻ + p] in place of ``nu``; the caller adds p to q̇ after the solve.
    """
    for i in range(n):
        pull[i] = -rate * (q[i] - home[i])
    for a in range(r):
        acc = 0.0
        for i in range(n):
            acc += c[a * n + i] * pull[i]
        nu[a] = nu[a] - acc
    for i in range(n):
        nu[r + i] = nu[r + i] - pull[i]
        nu[r + n + i] = nu[r + n + i] + pull[i]


@jit
def add_pull(increment, pull, n):
    """ι ż = ι ż_b + W⁺(ν̃ − W ι ż_b): add p back to the joint block after the solve."""
    for i in range(n):
        increment[i] = increment[i] + pull[i]


@jit
def multistep_update(hist, width, increment, coef, n_past, new):
    """z_{k+1} = b ι ż_k + Σ_i a_i z_{k−i} into ``new`` (numpy's order: b·inc, then += a_i z_{k−i}).

    ``hist`` is p × width flat, row 0 = z_k. Returns OK, NONFINITE, EXPLODED (an entry beyond
    EXPLOSION_LIMIT) or JUMPED (an entry moved by more than MAX_STEP_CHANGE from z_k), checked in
    that order like the numpy path.
    """
    b = coef[0]
    for i in range(width):
        new[i] = b * increment[i]
    for s in range(n_past):
        a = coef[1 + s]
        for i in range(width):
            new[i] += a * hist[s * width + i]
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


@jit
def shift_history(hist, width, p, new, samples, m, target):
    """Commit: z_{k+1} becomes row 0 of the history, l_d(t_k) the newest path sample."""
    for s in range(p - 1, 0, -1):
        for i in range(width):
            hist[s * width + i] = hist[(s - 1) * width + i]
    for i in range(width):
        hist[i] = new[i]
    for s in range(2, 0, -1):
        for d in range(m):
            samples[s * m + d] = samples[(s - 1) * m + d]
    for d in range(m):
        samples[d] = target[d]


# ---- buffer-level steps -------------------------------------------------------------------


@jit(inline="always")
def _block(fbuf, ibuf, slot, size):
    start = ibuf[slot]
    return fbuf[start : start + size]


@jit
def _finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@jit
def commit(fbuf, ibuf, target):
    """Multistep update with the increment in the INC block, checks, then commit.

    Returns OK, NONFINITE, EXPLODED or JUMPED; on failure nothing but the NEW block (the
    rejected state) has changed.
    """
    m = ibuf[I_M]
    p = ibuf[I_P]
    width = ibuf[I_WIDTH]
    hist = _block(fbuf, ibuf, O_HIST, p * width)
    inc = _block(fbuf, ibuf, O_INC, width)
    new = _block(fbuf, ibuf, O_NEW, width)
    k = ibuf[I_K]
    if k < ibuf[I_EULER_STEPS]:
        coef = _block(fbuf, ibuf, O_COEF_EULER, 2)
        n_past = 1
    else:
        n_past = ibuf[I_PCOEF]
        coef = _block(fbuf, ibuf, O_COEF, n_past + 1)
    status = multistep_update(hist, width, inc, coef, n_past, new)
    if status != OK:
        return status
    shift_history(hist, width, p, new, _block(fbuf, ibuf, O_SAMP, 3 * m), m, target)
    ibuf[I_NSAMP] = min(ibuf[I_NSAMP] + 1, 3)
    ibuf[I_K] = k + 1
    return OK


@jit(inline="always")
def _add_disturbance(nu, w, dt):
    for i in range(nu.shape[0]):
        nu[i] = nu[i] + dt * w[i]  # numpy: ν̃ + ι w


@jit(inline="always")
def _kinematics_joints(fbuf, ibuf, n):
    """q̂ when measurement noise is on, else q_k: where f, J and the ν̃ rows are evaluated."""
    if ibuf[I_DISTURB] & 1:
        return _block(fbuf, ibuf, O_QHAT, n)
    return _block(fbuf, ibuf, O_HIST, n)


@jit
def _fltve_after_kinematics(fbuf, ibuf, target, h, dt):
    n = ibuf[I_N]
    m = ibuf[I_M]
    j = ibuf[I_J]
    r = m + j
    width = 3 * n
    hist = _block(fbuf, ibuf, O_HIST, ibuf[I_P] * width)
    disturb = ibuf[I_DISTURB]
    q = _block(fbuf, ibuf, O_QHAT, n) if disturb & 1 else hist[:n]
    gamma = hist[n : 2 * n]
    theta = hist[2 * n : 3 * n]
    rate = _block(fbuf, ibuf, O_RATE, m)
    c = _block(fbuf, ibuf, O_C, r * n)
    nu = _block(fbuf, ibuf, O_NU, r + 2 * n)
    backward_difference(target, _block(fbuf, ibuf, O_SAMP, 3 * m), ibuf[I_NSAMP], dt, rate)
    fltve_nu(
        n, m, j, q, gamma, theta, target, rate, _block(fbuf, ibuf, O_POS, m),
        _block(fbuf, ibuf, O_BAND, 4 * n), ibuf[I_BAND_MODE], _block(fbuf, ibuf, O_TASK, j * (2 * n + 1)),
        h, dt, c, nu,
    )
    if disturb & 2:
        _add_disturbance(nu, _block(fbuf, ibuf, O_WNU, r + 2 * n), dt)
    home = _block(fbuf, ibuf, O_HOME, n + 1)
    pull = _block(fbuf, ibuf, O_PULL, n)
    home_gain = home[0]
    if home_gain != 0.0:
        home_pull_rhs(c, r, n, q, home[1:], home_gain * dt, nu, pull)
    else:
        for i in range(n):
            pull[i] = 0.0  # the fallback adds this block: it must not hold a stale pull
    if ibuf[I_LITERAL]:
        return FALLBACK  # NU holds ν̃ − W ι ż_b and PULL holds p for the literal pinv step
    inc = _block(fbuf, ibuf, O_INC, width)
    status = structured_min_norm(
        c, r, n, gamma, theta, nu, inc, _block(fbuf, ibuf, O_W, n),
        _block(fbuf, ibuf, O_V, n), _block(fbuf, ibuf, O_S, r * r), _block(fbuf, ibuf, O_A, r * r),
        _block(fbuf, ibuf, O_RHS, r), _block(fbuf, ibuf, O_CV, n),
    )
    if status != OK:
        return status  # on FALLBACK, NU holds ν̃ − W ι ż_b and PULL holds p for the pinv step
    if home_gain != 0.0:
        add_pull(inc, pull, n)
    return commit(fbuf, ibuf, target)


@jit
def _planar_kinematics_into_buffers(fbuf, ibuf):
    """f(q_k) into the POS block and J(q_k) into the C block, from the link lengths in LEN."""
    n = ibuf[I_N]
    planar_kinematics(
        _block(fbuf, ibuf, O_LEN, n), _kinematics_joints(fbuf, ibuf, n), _block(fbuf, ibuf, O_POS, 2),
        _block(fbuf, ibuf, O_C, 2 * n),
    )


@jit
def fltve_step_planar(fbuf, ibuf, target, h, dt):
    """One step of (18) for a planar arm (link lengths in the LEN block), kinematics included."""
    if not _finite(target):
        return BAD_TARGET
    _planar_kinematics_into_buffers(fbuf, ibuf)
    return _fltve_after_kinematics(fbuf, ibuf, target, h, dt)


@jit
def _copy_kinematics(fbuf, ibuf, position, jacobian):
    n = ibuf[I_N]
    m = ibuf[I_M]
    pos = _block(fbuf, ibuf, O_POS, m)
    c = _block(fbuf, ibuf, O_C, m * n)
    for a in range(m):
        pos[a] = position[a]
        for i in range(n):
            c[a * n + i] = jacobian[a, i]


@jit
def fltve_step_given(fbuf, ibuf, target, position, jacobian, h, dt):
    """One step of (18) with f(q_k) and J(q_k) (m × n) computed outside, e.g. by pinocchio."""
    if not _finite(target):
        return BAD_TARGET
    _copy_kinematics(fbuf, ibuf, position, jacobian)
    return _fltve_after_kinematics(fbuf, ibuf, target, h, dt)


@jit
def _conventional_after_kinematics(fbuf, ibuf, target, h, dt):
    n = ibuf[I_N]
    m = ibuf[I_M]
    rate = _block(fbuf, ibuf, O_RATE, m)
    pos = _block(fbuf, ibuf, O_POS, m)
    nu = _block(fbuf, ibuf, O_NU, m)
    backward_difference(target, _block(fbuf, ibuf, O_SAMP, 3 * m), ibuf[I_NSAMP], dt, rate)
    for a in range(m):
        nu[a] = dt * rate[a] - h * (pos[a] - target[a])
    if ibuf[I_DISTURB] & 2:
        _add_disturbance(nu, _block(fbuf, ibuf, O_WNU, m), dt)
    status = min_norm_rows(
        _block(fbuf, ibuf, O_C, m * n), m, n, nu, _block(fbuf, ibuf, O_INC, n),
        _block(fbuf, ibuf, O_S, m * m), _block(fbuf, ibuf, O_A, m * m), _block(fbuf, ibuf, O_RHS, m),
    )
    if status != OK:
        return status
    return commit(fbuf, ibuf, target)


@jit
def conventional_step_planar(fbuf, ibuf, target, h, dt):
    """One step of (19) for a planar arm; on FALLBACK the C and ν̃ blocks hold J and ρ for lstsq."""
    if not _finite(target):
        return BAD_TARGET
    _planar_kinematics_into_buffers(fbuf, ibuf)
    return _conventional_after_kinematics(fbuf, ibuf, target, h, dt)


@jit
def conventional_step_given(fbuf, ibuf, target, position, jacobian, h, dt):
    """One step of (19) with f(q_k), J(q_k) computed outside."""
    if not _finite(target):
        return BAD_TARGET
    _copy_kinematics(fbuf, ibuf, position, jacobian)
    return _conventional_after_kinematics(fbuf, ibuf, target, h, dt)
