"""One step of FLTVE (18) and of the conventional ZND step (19) on a :class:`~fltve_lab.numerics.state.StepState`.

The only implementation of the step; the tests compare it with the literal, as-printed W⁺ν of
(9) (:mod:`fltve_lab.model.literal`). One step of (18), z = [q; γ; θ] (γ slack_upper, θ slack_lower):

1. f(q_k), J(q_k) (planar arm inside the kernel, or given, e.g. by pinocchio), at q̂ = q + noise
   when measurement noise is on;
2. l̇_d(t_k) by the backward difference; ν̃ = [ι l̇_d − h (f − l_d); ι (d − B q); ν⁺; ν⁻] with
   ν⁺ = ι q̇⁺ − h (q − q⁺ + γ²), ν⁻ = −ι q̇⁻ − h (θ² − q + q⁻), plus ι w under a ν disturbance;
3. the repeatable variant (home gain c > 0): ν̃ − W ι ż_b with ι ż_b = [−c ι (q − q(t₀)); 0; 0];
4. ι ż_k = W⁺ν̃ by the Schur complement (:mod:`fltve_lab.numerics.min_norm`), or FALLBACK to the
   caller's literal pinv; then ι ż_b added back;
5. z_{k+1} = b ι ż_k + Σ a_i z_{k−i}, the divergence checks, the commit
   (:func:`fltve_lab.numerics.multistep.commit`).

(19) is the same with z = q, ρ = ι l̇_d − h (f − l_d) and ι q̇ = J⁺ρ. Arguments besides the state:
l_d(t_k) ``target`` (metres), h ``gain`` (h = λι), ι ``dt`` (seconds); the settings that change
rarely (home gain c, band mode, noise and disturbance flags, literal solver) are fields of the
state (:func:`~fltve_lab.numerics.state.set_step_settings`).
"""

from __future__ import annotations

import math

from fltve_lab.numerics._jit import jit
from fltve_lab.numerics.min_norm import min_norm_rows, structured_min_norm, subtract_rows_product
from fltve_lab.numerics.multistep import backward_difference, commit
from fltve_lab.numerics.planar import planar_kinematics
from fltve_lab.numerics.status import BAD_TARGET, FALLBACK, OK

__all__ = ["tracking_rows", "fltve_nu", "home_pull_rhs", "add_pull", "fltve_step", "conventional_step"]


@jit(inline="always")
def tracking_rows(out, rate, position, target, gain, dt):
    """ι l̇_d − h (f − l_d) into the first m entries of ``out``: ν̃'s tracking rows in (18), ρ in (19)."""
    for a in range(target.shape[0]):
        out[a] = dt * rate[a] - gain * (position[a] - target[a])


@jit
def fltve_nu(state, q, gamma, theta, target, rate, gain, dt, band_mode):
    """ν̃ of (18) into ``state.nu`` and the task rows A into ``state.constraint_rows`` (below J).

    f(q) must be in ``state.position`` and J in the first m rows of C. ``rate`` is l̇_d(t_k).
    Row order of ν̃: tracking, task, upper, lower (as :func:`fltve_lab.model.solvers.assemble_w`).
    """
    n = state.n
    m = state.m
    j = state.j
    r = m + j
    c = state.constraint_rows
    nu = state.nu
    pos = state.position
    band = state.band
    task = state.task
    tracking_rows(nu, rate, pos, target, gain, dt)
    stride = 2 * n + 1
    for row in range(j):
        acc = 0.0
        for i in range(n):
            c[(m + row) * n + i] = task[row * stride + i]
            acc += task[row * stride + n + i] * q[i]
        nu[m + row] = dt * (task[row * stride + 2 * n] - acc)
    for i in range(n):
        if band_mode == 0:  # ConstantBand: q∓ = centre ∓ half width, q̇∓ = 0
            lower = band[i] - band[n + i]
            upper = band[i] + band[n + i]
            lower_rate = 0.0
            upper_rate = 0.0
        else:
            lower = band[i]
            upper = band[n + i]
            lower_rate = band[2 * n + i]
            upper_rate = band[3 * n + i]
        nu[r + i] = dt * upper_rate - gain * (q[i] - upper + gamma[i] * gamma[i])
        nu[r + n + i] = -dt * lower_rate - gain * (theta[i] * theta[i] - q[i] + lower)


@jit
def home_pull_rhs(state, q, rate):
    """The repeatable variant's right-hand side, as :func:`fltve_lab.model.solvers.nearest_solution`.

    p = −rate (q − q(t₀)) into ``state.pull`` (rate = c ι for (18), c for (10)), and ν̃ − W [p; 0; 0]
    = [ν_C − C p; ν⁺ − p; ν⁻ + p] in place of ``state.nu``; :func:`add_pull` adds p to q̇ after the solve.
    """
    n = state.n
    r = state.m + state.j
    nu = state.nu
    pull = state.pull
    home = state.home
    for i in range(n):
        pull[i] = -rate * (q[i] - home[i])
    subtract_rows_product(state.constraint_rows, r, n, pull, nu, nu)  # ν_C − C p
    for i in range(n):
        nu[r + i] = nu[r + i] - pull[i]
        nu[r + n + i] = nu[r + n + i] + pull[i]


@jit
def add_pull(increment, pull, n):
    """ι ż = ι ż_b + W⁺(ν̃ − W ι ż_b): add p back to the joint block after the solve."""
    for i in range(n):
        increment[i] = increment[i] + pull[i]


@jit
def _finite(x):
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


@jit(inline="always")
def _add_disturbance(nu, w, dt):
    for i in range(w.shape[0]):
        nu[i] = nu[i] + dt * w[i]  # numpy: ν̃ + ι w


@jit(inline="always")
def _kinematics(state, position, jacobian):
    """The joints q where f, J and the ν̃ rows are evaluated (q̂ when measurement noise is on, else
    q_k); f(q) into ``state.position`` and J(q) into the first m rows of C: the planar arm's
    (``state.link_lengths``) when ``position`` is None, else the given f (m,) and J (m × n)."""
    q = state.measured if state.noisy else state.history[: state.n]
    if position is None:
        planar_kinematics(state.link_lengths, q, state.position, state.constraint_rows)
    else:
        n = state.n
        for a in range(state.m):
            state.position[a] = position[a]
            for i in range(n):
                state.constraint_rows[a * n + i] = jacobian[a, i]
    return q


@jit
def fltve_step(state, target, position, jacobian, gain, dt):
    """One step of (18); returns a status. ``position``, ``jacobian``: f(q_k), J(q_k) computed
    outside (e.g. by pinocchio), or None for the planar arm evaluated here.

    Each field is read once here and handed on (a structref field read costs a few ns, and a
    step reads dozens).
    """
    if not _finite(target):
        return BAD_TARGET
    n = state.n
    hist = state.history
    q = _kinematics(state, position, jacobian)
    gamma = hist[n : 2 * n]
    theta = hist[2 * n : 3 * n]
    rate = state.target_rate
    pull = state.pull
    increment = state.increment
    home_gain = state.home_gain
    backward_difference(target, state.samples, state.sample_count, dt, rate)
    fltve_nu(state, q, gamma, theta, target, rate, gain, dt, state.band_mode)
    if state.disturbed:
        _add_disturbance(state.nu, state.nu_disturbance, dt)
    if home_gain != 0.0:
        home_pull_rhs(state, q, home_gain * dt)
    else:
        for i in range(n):
            pull[i] = 0.0  # the fallback adds this block: it must not hold a stale pull
    if state.literal:
        return FALLBACK  # nu holds ν̃ − W ι ż_b and pull holds p for the literal pinv step
    status = structured_min_norm(state, gamma, theta, increment)
    if status != OK:
        return status  # on FALLBACK, nu holds ν̃ − W ι ż_b and pull holds p for the pinv step
    if home_gain != 0.0:
        add_pull(increment, pull, n)
    return commit(state, target)


@jit
def conventional_step(state, target, position, jacobian, gain, dt):
    """One step of (19) (kinematics as :func:`fltve_step`); on FALLBACK C and ν̃ hold J and ρ for lstsq."""
    if not _finite(target):
        return BAD_TARGET
    _kinematics(state, position, jacobian)
    rate = state.target_rate
    nu = state.nu
    backward_difference(target, state.samples, state.sample_count, dt, rate)
    tracking_rows(nu, rate, state.position, target, gain, dt)
    if state.disturbed:
        _add_disturbance(nu, state.nu_disturbance, dt)
    status = min_norm_rows(state)
    if status != OK:
        return status
    return commit(state, target)
