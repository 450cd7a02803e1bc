"""The one compiled run loop (shared by ``run``/``simulate``, ``sweep`` and the lab's whole runs), and ż of (10).

:func:`run_steps` steps a planar arm's :class:`~fltve_lab.numerics.state.StepState` along a
:class:`~fltve_lab.numerics.planar.PlanarPath` through the kernels ``controller.step`` calls
(:mod:`fltve_lab.numerics.step`), writing traces for :func:`fltve_lab.run.simulate.simulate` or a
summary row per configuration for :func:`sweep_planar_fltve` (numba compiles one specialisation
per caller: the unused branch of ``is None`` is pruned, so neither pays for the other).
"""

from __future__ import annotations

import math

import numba
import numpy as np

from fltve_lab.numerics._jit import jit
from fltve_lab.numerics.min_norm import pinv_increment, structured_min_norm
from fltve_lab.numerics.multistep import commit
from fltve_lab.numerics.planar import path_point, path_rate_point, planar_kinematics
from fltve_lab.numerics.state import new_step_state, set_step_settings
from fltve_lab.numerics.status import FALLBACK, OK
from fltve_lab.numerics.step import add_pull, conventional_step, fltve_nu, fltve_step, home_pull_rhs

__all__ = ["SUMMARY_FIELDS", "run_steps", "sweep_planar_fltve", "continuous_rate_planar"]

SUMMARY_FIELDS = (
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
"""Columns of a run's summary row (status: a :mod:`~fltve_lab.numerics.status` code; cycles and
cycle_change as :func:`fltve_lab.run.cycles.cycle_metrics`, cycle_change NaN before the first period
ends; the errors are NaN when the run stopped early: the caller re-runs it for the partial metrics)."""


@jit(inline="always")
def _tracking_error(position, target):
    return math.sqrt((position[0] - target[0]) ** 2 + (position[1] - target[1]) ** 2)


@jit(inline="always")
def _band_excursion(q, band, q_sum0):
    """max_i max(q − q⁺, q⁻ − q) of a constant band (centre, half width), and |Σq − Σq(t₀)|."""
    n = q.shape[0]
    violation = -math.inf
    total = 0.0
    for i in range(n):
        lower = band[i] - band[n + i]
        upper = band[i] + band[n + i]
        violation = max(violation, max(q[i] - upper, lower - q[i]))
        total += q[i]
    return violation, abs(total - q_sum0)


@jit
def run_steps(state, conventional, gain, dt, path, first, stop, states, desired, summary, cycle_period):
    """Steps k = first … stop−1 of a run; returns (steps committed, status of the step that stopped it).

    Args:
        state: A planar arm's StepState, band, task, q(t₀) and settings set (a constant band, no
            disturbance, the structured solver; home gain c as the state's ``home_gain``).
        conventional: (19) instead of (18).
        gain: h = λι.
        dt: ι, seconds.
        path: The PlanarPath l_d(t).
        first, stop: The steps to run.
        states: (K + 1, width) trace, or None. With traces, ``desired[k]`` must hold l_d(t_k) on
            entry; a committed step writes ``states[k + 1]`` and ``desired[k + 1]``, and the loop
            returns at the first status other than OK (nothing of that step committed: the caller
            runs it through ``controller.step``, same fallback, same exception and message).
        desired: (K + 1, m) trace, or None (with ``states``).
        summary: A :data:`SUMMARY_FIELDS` row to fill instead of traces (``first`` must be 0; FLTVE
            only, ``conventional`` is not read), or None. The loop then takes the pinv fallback
            itself, stops only on a divergence, and keeps the last half's errors for the median and
            running maxima of the rest (:func:`fltve_lab.run.results.compute_metrics`).
        cycle_period: The path's period P (s) for the cycle metrics of ``summary``: cycle c ends at
            step round(c P / ι), as :func:`fltve_lab.run.cycles.cycle_end_step`.
    """
    n = state.n
    width = state.width
    hist = state.history
    q = hist[:n]  # z_k's joint block: the history is shifted in place, so the view stays z_k's
    target = state.target
    band = state.band  # fields read once per run: a structref field read costs a few ns
    position = state.position
    if summary is not None:
        tail_start = stop // 2
        tail = np.empty(max(stop - tail_start, 1))
        steady_max = -math.inf
        q_sum0 = 0.0
        for i in range(n):
            q_sum0 += q[i]
        cycle_start = q.copy()
        cycles = 0
        cycle_change = math.nan
        next_end = round(1 * cycle_period / dt)
        worst_violation, worst_drift = _band_excursion(q, band, q_sum0)
        fallbacks = 0
        summary[5] = OK
        summary[6] = -1
    status = OK
    done = first
    for k in range(first, stop):
        if desired is not None:
            target = desired[k]
            if conventional:
                status = conventional_step(state, target, None, None, gain, dt)
            else:
                status = fltve_step(state, target, None, None, gain, dt)
        else:  # a summary row, FLTVE's: numba prunes on the None, so a sweep never compiles (19)
            path_point(path, k * dt, target)
            status = fltve_step(state, target, None, None, gain, dt)
        if summary is not None:
            if k > 0 and k - 1 >= tail_start:  # e_k = |f(q_k) − l_d(t_k)|, f evaluated by the step
                error = _tracking_error(position, target)
                tail[k - 1 - tail_start] = error
                steady_max = max(steady_max, error)
            if status == FALLBACK:
                fallbacks += 1
                pinv_increment(state)
                if state.home_gain != 0.0:
                    add_pull(state.increment, state.pull, n)
                status = commit(state, target)
            if status != OK:
                summary[5] = status
                summary[6] = k
                break
        elif status != OK:
            return k - first, status
        done = k + 1
        if states is not None:
            row = states[k + 1]
            for i in range(width):
                row[i] = hist[i]
            path_point(path, (k + 1) * dt, desired[k + 1])
        if summary is not None:
            if done == next_end:
                cycle_change = 0.0
                for i in range(n):
                    cycle_change = max(cycle_change, abs(q[i] - cycle_start[i]))
                    cycle_start[i] = q[i]
                cycles += 1
                next_end = round((cycles + 1) * cycle_period / dt)
            violation, drift = _band_excursion(q, band, q_sum0)
            worst_violation = max(worst_violation, violation)
            worst_drift = max(worst_drift, drift)
    if summary is not None:
        if done == stop:
            if done > 0:  # the error after the last step: f(q(t_done)) − l_d(t_done)
                path_point(path, done * dt, target)
                planar_kinematics(state.link_lengths, q, position, state.constraint_rows)
                error = _tracking_error(position, target)
                if done - 1 >= tail_start:
                    tail[done - 1 - tail_start] = error
                    steady_max = max(steady_max, error)
            summary[0] = np.median(tail[: stop - tail_start])
            summary[1] = steady_max
        else:
            summary[0] = math.nan  # the caller re-runs a partial run for its metrics (rare)
            summary[1] = math.nan
        summary[2] = worst_violation
        summary[3] = worst_drift
        summary[4] = done
        summary[7] = fallbacks
        summary[8] = cycles
        summary[9] = cycle_change
    return done - first, status


@jit
def _sweep_state(lengths, q0, slack0, half_width, posture, home_gain, coef, euler_steps):
    """The StepState of one sweep configuration at t₀: band q(t₀) ± w, posture task A = 1ᵀ, B = 0, d = 0."""
    n = q0.shape[0]
    p = coef.shape[0] - 1
    width = 3 * n
    state = new_step_state(n, 2, 1 if posture else 0, p, width, euler_steps)
    hist = state.history
    for s in range(p):
        for i in range(n):
            hist[s * width + i] = q0[i]
            hist[s * width + n + i] = slack0
            hist[s * width + 2 * n + i] = slack0
    state.coefficients[:] = coef
    set_step_settings(state, home_gain, 0, False, False, False)
    for i in range(n):
        state.link_lengths[i] = lengths[i]
        state.home[i] = q0[i]
        state.band[i] = q0[i]
        state.band[n + i] = half_width
        if posture:
            state.task[i] = 1.0
    return state


@jit(parallel=True)
def sweep_planar_fltve(lengths, q0, slack0, configs, steps, path, cycle_period, coef, euler_steps, out):
    """FLTVE (18) over configurations in parallel, each through :func:`run_steps`.

    Args:
        lengths: The planar arm's links (m); q0: q(t₀) (rad); slack0: γ(t₀) = θ(t₀).
        configs: Rows (ι s, h, band half width rad, posture 0/1, home gain c 1/s).
        steps: K = round(T/ι) per row (int64).
        path: The PlanarPath; cycle_period: its period P (s) for the cycle metrics.
        coef: (b, a_0 …) of the formula; euler_steps: start-up steps by Euler.
        out: Rows receive :data:`SUMMARY_FIELDS`.
    """
    for index in numba.prange(configs.shape[0]):
        posture = configs[index, 3] > 0.5
        state = _sweep_state(lengths, q0, slack0, configs[index, 2], posture, configs[index, 4], coef, euler_steps)
        run_steps(state, False, configs[index, 1], configs[index, 0], path, 0, steps[index], None, None, out[index], cycle_period)


@jit
def continuous_rate_planar(state, z, t, path, rate_step, lam, out, work):
    """ż = W⁺(z) ν(z, t) of (10) for a planar arm and a constant band; returns a status.

    With the state's ``home_gain`` c > 0 (1/s): ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0].
    The kernels of the FLTVE step with ι = 1 and h = λ, which turns ν̃ into ν exactly as
    :class:`fltve_lab.run.reference.ContinuousSystem` does; l_d(t) by ``path_point`` and l̇_d(t) by
    ``path_rate_point`` (central difference of step δ = ``rate_step`` s). ``state`` holds the
    band, the task rows, q(t₀) and the link lengths (its history is unused); ``work`` is 4 × m
    scratch. On FALLBACK ``out`` is untouched and the caller evaluates the literal pinv.
    """
    n = state.n
    target = state.target
    target_rate = state.target_rate
    path_point(path, t, target)
    path_rate_point(path, t, rate_step, target_rate, work)
    q = z[:n]
    gamma = z[n : 2 * n]
    theta = z[2 * n : 3 * n]
    planar_kinematics(state.link_lengths, q, state.position, state.constraint_rows)
    fltve_nu(state, q, gamma, theta, target, target_rate, lam, 1.0, 0)
    home_gain = state.home_gain
    if home_gain != 0.0:
        home_pull_rhs(state, q, home_gain)
    status = structured_min_norm(state, gamma, theta, out)
    if status == OK and home_gain != 0.0:
        add_pull(out, state.pull, n)
    return status
