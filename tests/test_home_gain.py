"""FLTVE's repeatable variant (issue 14): ż = ż_b + W⁺(ν − W ż_b), ż_b = [−c (q − q(t₀)); 0; 0].

Independent checks: the literal SVD pseudo-inverse, the residual W ż − ν, the definition "the
solution of W ż = ν nearest to ż_b" computed by scipy's null space, the numpy and compiled paths
against each other, and the long-run figures the issue measured independently on the paper's
settings (ι = 0.01 s, h = 0.1, ±15°, posture on, 20 cycles of 48 s).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import null_space

from fltve_lab.control.controllers import FltveController
from fltve_lab.run.cycles import per_cycle
from fltve_lab.errors import ConfigurationError
from fltve_lab.numerics import status as S
from fltve_lab.numerics.min_norm import structured_min_norm
from fltve_lab.numerics.state import new_step_state
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PAPER_PATH_PERIOD
from fltve_lab.run.reference import ContinuousSystem
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.model.literal import LiteralStep
from fltve_lab.model.solvers import assemble_w, home_pull, min_norm_pinv, min_norm_structured, nearest_solution
from fltve_lab.run.sweep import run_sweep
from fltve_lab.model.tasks import PostureTask

PAPER_Q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
SEEDS = range(12)


def random_system(seed: int, n: int = 6, r: int = 3):
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(r, n))
    gamma = rng.uniform(0.2, 2.0, size=n) * rng.choice([-1.0, 1.0], size=n)
    theta = rng.uniform(0.2, 2.0, size=n) * rng.choice([-1.0, 1.0], size=n)
    nu = rng.normal(size=r + 2 * n)
    q = rng.normal(size=n)
    home = rng.normal(size=n)
    return rows, gamma, theta, nu, q, home


@pytest.mark.parametrize("seed", SEEDS)
def test_zero_home_gain_is_exactly_the_minimum_norm_step(seed):
    rows, gamma, theta, nu, q, home = random_system(seed)
    pull = home_pull(q, home, 0.0)
    np.testing.assert_array_equal(pull, np.zeros(6))
    np.testing.assert_array_equal(nearest_solution(rows, gamma, theta, nu, pull), min_norm_structured(rows, gamma, theta, nu))
    np.testing.assert_array_equal(
        nearest_solution(rows, gamma, theta, nu, pull, solver="pinv"), min_norm_pinv(assemble_w(rows, gamma, theta), nu)
    )


def test_zero_home_gain_runs_bit_for_bit_like_the_minimum_norm_kernel():
    """The compiled step with c = 0 equals the structured W⁺ν̃ kernel of the same ν̃ exactly."""
    arm = PlanarArm([1.0] * 6)
    controller = FltveController(arm, PAPER_Q0, dt=0.01, gain=0.1, limits=ConstantBand(PAPER_Q0, np.pi / 12),
                                 task=PostureTask(), home_gain=0.0)
    engine = controller.engine
    for k in range(50):
        controller.step(arm.position(PAPER_Q0) + 0.01 * np.array([np.sin(0.1 * k), 0.0]))
    n, r = 6, 3
    out = np.empty(3 * n)
    system = new_step_state(n, r, 0, 1, 3 * n, 0)  # a fresh state holding only C and ν̃
    system.arrays().constraint_rows[:] = engine.c_rows.ravel()
    system.arrays().nu[:] = engine.nu
    status = structured_min_norm(system, engine.hist[1, n:2 * n].copy(), engine.hist[1, 2 * n:].copy(), out)
    assert status == S.OK
    np.testing.assert_array_equal(out, engine.inc)
    np.testing.assert_array_equal(engine.pull, np.zeros(n))


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("solver", ["structured", "pinv"])
def test_positive_home_gain_still_solves_w_zdot_equals_nu_and_is_nearest_to_the_pull(seed, solver):
    rows, gamma, theta, nu, q, home = random_system(seed)
    pull = home_pull(q, home, 0.3)
    np.testing.assert_allclose(pull, -0.3 * (q - home), rtol=0, atol=0)
    w = assemble_w(rows, gamma, theta)
    zdot = nearest_solution(rows, gamma, theta, nu, pull, solver=solver)
    np.testing.assert_allclose(w @ zdot, nu, rtol=0, atol=1e-12)
    # nearest to ż_b among all solutions: ż = x_p + N y with y minimising ‖x_p + N y − ż_b‖
    preferred = np.concatenate([pull, np.zeros(12)])
    particular = np.linalg.lstsq(w, nu, rcond=None)[0]
    basis = null_space(w)
    nearest = particular + basis @ (basis.T @ (preferred - particular))
    np.testing.assert_allclose(zdot, nearest, rtol=0, atol=1e-12)
    assert np.linalg.norm(zdot - preferred) < np.linalg.norm(min_norm_pinv(w, nu) - preferred)


def test_home_gain_must_be_finite_and_non_negative():
    arm = PlanarArm([1.0] * 6)
    band = ConstantBand(PAPER_Q0, np.pi / 12)
    for bad in (-0.1, float("nan"), float("inf"), "fast"):
        with pytest.raises(ConfigurationError, match="home gain c must be"):
            FltveController(arm, PAPER_Q0, dt=0.01, gain=0.1, limits=band, home_gain=bad)
    with pytest.raises(ConfigurationError, match="home gain c must be a finite number >= 0 in 1/s"):
        RunConfig(home_gain=-1.0)
    with pytest.raises(ConfigurationError, match="conventional algorithm has none"):
        RunConfig(algorithm="conventional", home_gain=0.1)


@pytest.mark.parametrize("solver", ["structured", "pinv"])
def test_compiled_step_is_the_printed_step_with_a_home_gain(solver):
    """The compiled step vs the step as printed (literal pinv) over 3000 steps with c = 0.5/s."""
    arm = PlanarArm([1.0] * 6)
    band = ConstantBand(PAPER_Q0, np.pi / 12)
    start = arm.position(PAPER_Q0)
    controller = FltveController(arm, PAPER_Q0, dt=0.01, gain=0.1, limits=band, task=PostureTask(),
                                 home_gain=0.5, solver=solver)
    literal = LiteralStep(controller)
    for k in range(3000):
        t = k * 0.01
        target = start + 0.3 * np.array([np.sin(np.pi * t / 8), np.sin(np.pi * t / 12)])
        controller.step(target)
        literal.step(target)
    np.testing.assert_allclose(controller.state, literal.state, rtol=0, atol=1e-10)


def test_pinv_fallback_of_the_compiled_step_adds_the_pull():
    """From a stretched arm (σ_min(J) = 0, S singular) the kernel falls back to pinv; it must pull alike."""
    arm = PlanarArm([1.0] * 3)
    q0 = np.zeros(3)
    band = ConstantBand(q0, 0.5)
    # The only singular state that does not diverge at once is q(t₀) itself, where the pull toward
    # q(t₀) is zero; a home elsewhere makes the pull nonzero on the one step that takes the fallback.
    controller = FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, home_gain=2.0, slack0=np.array([1.0, 0.8, 1.2]),
                                 home=np.array([0.05, -0.02, 0.01]))
    literal = LiteralStep(controller)
    target = arm.position(q0) + np.array([-0.01, 0.02])
    controller.step(target)
    literal.step(target)
    reference = FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, slack0=np.array([1.0, 0.8, 1.2]))
    reference.step(target)
    np.testing.assert_allclose(controller.state, literal.state, rtol=0, atol=1e-13)
    assert np.max(np.abs(controller.state - reference.state)) > 1e-5  # the pull moved the step


def test_continuous_reference_compiled_rate_equals_numpy_rate_with_a_home_gain():
    from fltve_lab.run.compiled_runs import continuous_rate_function

    system = ContinuousSystem(RunConfig(home_gain=0.2))
    rate = continuous_rate_function(system)
    assert rate is not None
    rng = np.random.default_rng(3)
    for t in (0.0, 7.3, 31.0):
        z = system.initial_state + 0.05 * rng.normal(size=18)
        np.testing.assert_allclose(rate(t, z), system.rate(t, z), rtol=0, atol=1e-13)
        constraint_rows, gamma, theta, nu = system.nu(t, z)
        np.testing.assert_allclose(assemble_w(constraint_rows, gamma, theta) @ rate(t, z), nu, rtol=0, atol=1e-12)


# ---- the long run on the paper's settings -----------------------------------------------------

TWENTY_CYCLES = 20 * PAPER_PATH_PERIOD  # 960 s, 96 000 steps (~0.3 s compiled)


@pytest.fixture(scope="module")
def long_runs():
    return {c: simulate(RunConfig(duration=TWENTY_CYCLES, home_gain=c)) for c in (0.0, 0.1)}


def test_home_gain_keeps_the_band_over_twenty_cycles_and_the_posture_repeats(long_runs):
    result = long_runs[0.1]
    assert result.failure is None
    summary = result.summary()
    assert summary["cycles"] == 20
    assert summary["cycle_change"] < 1e-6
    # the independent measurement: worst margin per cycle −1.8e-5 rad once settled,
    # steady error 2.2e-9 m; the closest approach of the whole run is cycle 1's (start-up), inside
    cycles = per_cycle(result.q, result.lower, result.upper, 0.01, PAPER_PATH_PERIOD)
    np.testing.assert_allclose(cycles.worst_margin[4:], -1.78e-5, rtol=0.01)
    assert result.metrics.max_limit_violation == np.max(cycles.worst_margin) < 0
    np.testing.assert_allclose(result.metrics.steady_error_median, 2.2e-9, rtol=0.1)
    # the end-of-cycle posture converges geometrically (a fixed point): each cycle's change shrinks
    assert np.all(np.diff(np.log(cycles.joint_change)) < -0.5)


def test_paper_scheme_drifts_out_of_its_band_in_cycle_eight(long_runs):
    """The paper's minimum-norm step (c = 0): its cycle change is reported, and it is not small."""
    result = long_runs[0.0]
    summary = result.summary()
    assert summary["cycles"] == 20
    assert summary["cycle_change"] > 1e-3  # reported, not repeatable
    cycles = per_cycle(result.q, result.lower, result.upper, 0.01, PAPER_PATH_PERIOD)
    assert np.all(cycles.worst_margin[:6] < 0)  # cycles 1–6 inside (issue: −1e-5 … −2e-11)
    np.testing.assert_allclose(cycles.worst_margin[6], 7e-8, rtol=0.1)  # cycle 7: +7e-8
    np.testing.assert_allclose(cycles.worst_margin[7], 5.4e-3, rtol=0.02)  # cycle 8: +5.4e-3
    np.testing.assert_allclose(cycles.worst_margin[8], 1.3e-2, rtol=0.05)  # cycle 9: +1.3e-2
    # Outside in every cycle from the eighth on. How far, past cycle 9, rests on last bits: a
    # 1-ulp change of the path's offset c = f(q(t₀)) moved cycle 12 from above 1e-3 to 6.2e-4.
    assert np.all(cycles.worst_margin[7:] > 0)
    assert np.min(cycles.joint_change) > 1e-3  # every cycle ends elsewhere


def test_sweep_runs_home_gain_as_a_dimension_like_simulate():
    base = RunConfig(duration=150.0)
    result = run_sweep(base, gains=(0.1,), widths_deg=(15.0,), postures=(True,), home_gains=(0.0, 0.1))
    assert [cell.config.home_gain for cell in result.cells] == [0.0, 0.1]
    for cell in result.cells:
        assert cell.engine == "compiled"
        run = simulate(cell.config)
        expected = run.metrics
        np.testing.assert_allclose(cell.max_limit_violation, expected.max_limit_violation, rtol=0, atol=1e-12)
        np.testing.assert_allclose(cell.steady_error_median, expected.steady_error_median, rtol=0, atol=1e-15)
        assert cell.cycles == run.cycles.cycles == 3
        np.testing.assert_allclose(cell.cycle_change, run.cycles.cycle_change, rtol=1e-9)
    assert result.cells[0].max_limit_violation != result.cells[1].max_limit_violation
    with pytest.raises(ConfigurationError, match="home gain c must be"):
        run_sweep(base, gains=(0.1,), widths_deg=(15.0,), postures=(True,), home_gains=(-1.0,))
