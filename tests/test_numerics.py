"""The compiled kernels one by one against independent numpy computations and the literal pinv.

Whole steps and runs against the step as printed: tests/test_literal_reference.py.
"""

from __future__ import annotations

import numpy as np
import pytest

from fltve_lab.model import solvers
from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.model.disturbances import Disturbance
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.numerics import status as S
from fltve_lab.numerics.min_norm import structured_min_norm
from fltve_lab.numerics.multistep import backward_difference
from fltve_lab.numerics.planar import planar_kinematics
from fltve_lab.numerics.small_matrices import certainly_well_conditioned, symmetric_condition
from fltve_lab.numerics.state import new_step_state
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.literal import LiteralStep
from fltve_lab.model.limits import ConstantBand, OscillatingBand, ShrinkingBand
from fltve_lab.model.paths import BackwardDifference, CirclePath, PaperPath
from fltve_lab.model.robots import load_robot
from fltve_lab.model.tasks import CoupleJointsTask, LockJointTask, PostureTask

PAPER_Q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
ARM6 = PlanarArm([1.0] * 6)


# ---- kernels ------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("n", [2, 6, 13])
def test_planar_kinematics_kernel_matches_planar_arm(seed, n):
    rng = np.random.default_rng(seed)
    arm = PlanarArm(rng.uniform(0.3, 1.5, size=n))
    q = rng.uniform(-np.pi, np.pi, size=n)
    position, jacobian = np.zeros(2), np.zeros(2 * n)
    planar_kinematics(np.array(arm.link_lengths), q, position, jacobian)
    expected_position, expected_jacobian = arm.position_and_jacobian(q)
    np.testing.assert_allclose(position, expected_position, rtol=0, atol=1e-14)
    np.testing.assert_allclose(jacobian.reshape(2, n), expected_jacobian, rtol=0, atol=1e-14)


def test_backward_difference_kernel_matches_the_online_estimate():
    rng = np.random.default_rng(3)
    samples = rng.normal(size=(5, 3))
    reference = BackwardDifference(0.01)
    history = np.zeros(9)
    for k, sample in enumerate(samples):
        rate = np.zeros(3)
        backward_difference(sample, history, min(k, 3), 0.01, rate)
        np.testing.assert_allclose(rate, reference.push(sample), rtol=1e-15, atol=1e-12)
        history[3:] = history[:6].copy()
        history[:3] = sample


@pytest.mark.parametrize("r", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("log_cond", [0, 2, 5, 5.9, 6.1, 7, 10, 14])
def test_symmetric_condition_matches_numpy_cond(r, log_cond):
    rng = np.random.default_rng(int(10 * log_cond) + r)
    basis, _ = np.linalg.qr(rng.normal(size=(r, r)))
    eigenvalues = np.geomspace(3.0, 3.0 / 10**log_cond, r) if r > 1 else np.array([2.5])
    s = (basis * eigenvalues) @ basis.T
    work = np.zeros(r * r)
    expected = np.linalg.cond(s)
    got = symmetric_condition(s.ravel().copy(), r, work)
    # Near the 1e6 fallback limit (within a factor 10) Jacobi gives numpy's value to 1e-9; away
    # from it the closed form (r ≤ 3) is good to ~eps·cond, which cannot change the decision.
    if 2e5 < expected < 5e6:
        np.testing.assert_allclose(got, expected, rtol=1e-9)
    elif expected < 1e8:
        np.testing.assert_allclose(got, expected, rtol=max(1e-12, 1e-12 * expected))
    assert (got <= S.SCHUR_CONDITION_LIMIT) == (expected <= S.SCHUR_CONDITION_LIMIT)


def test_symmetric_condition_of_singular_and_zero_matrices_is_inf_and_nan_like_numpy():
    work = np.zeros(9)
    singular = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    assert symmetric_condition(singular.ravel(), 3, work) > 1e15
    assert np.isnan(symmetric_condition(np.zeros(9), 3, work))
    assert np.isnan(symmetric_condition(np.zeros(4), 2, np.zeros(4)))
    assert symmetric_condition(np.array([2.0, 0.0, 0.0, 0.0]), 2, np.zeros(4)) == np.inf


@pytest.mark.parametrize("r", [2, 3])
def test_cheap_condition_bounds_never_pass_a_matrix_the_exact_test_rejects(r):
    # certainly_well_conditioned may only say True where the exact extremes would pass both the
    # condition limit and the floor, so skipping them cannot change a fallback decision.
    rng = np.random.default_rng(r)
    limit = S.SCHUR_CONDITION_LIMIT
    passed = 0
    for log_cond in np.linspace(0, 9, 400):
        basis, _ = np.linalg.qr(rng.normal(size=(r, r)))
        scale = 10.0 ** rng.uniform(-8, 3)
        eigenvalues = scale * np.geomspace(1.0, 10.0**-log_cond, r)
        s = (basis * eigenvalues) @ basis.T
        singular = np.linalg.svd(s, compute_uv=False)
        for floor in (0.0, singular[-1] / 3, singular[-1], singular[-1] * 3):
            if certainly_well_conditioned(s.ravel().copy(), r, floor):
                passed += 1
                assert singular[0] / singular[-1] <= limit and singular[-1] >= floor, (log_cond, floor)
    assert passed > 100  # and it does decide the common, well-conditioned case
    assert not certainly_well_conditioned(np.zeros(r * r), r, 0.0)
    assert not certainly_well_conditioned(-np.eye(r).ravel(), r, 0.0)


def kernel_solve(rows, gamma, theta, nu):
    """structured_min_norm kernel on fresh buffers; returns (status, ż)."""
    r, n = rows.shape
    out = np.zeros(3 * n)
    state = new_step_state(n, r, 0, 1, 3 * n, 0)  # r constraint rows C, no task
    state.arrays().constraint_rows[:] = rows.ravel()
    state.arrays().nu[:] = nu
    status = structured_min_norm(state, gamma.copy(), theta.copy(), out)
    return status, out


def random_system(seed, n=6, r=3):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(size=(r, n)),
        rng.uniform(0.2, 2.0, size=n) * rng.choice([-1, 1], size=n),
        rng.uniform(0.2, 2.0, size=n) * rng.choice([-1, 1], size=n),
        rng.normal(size=r + 2 * n),
    )


@pytest.mark.parametrize("seed", range(20))
@pytest.mark.parametrize("shape", [(6, 3), (6, 2), (12, 3), (50, 3), (7, 5)])
def test_structured_kernel_equals_the_literal_pinv(seed, shape):
    n, r = shape
    rows, gamma, theta, nu = random_system(seed, n, r)
    status, fast = kernel_solve(rows, gamma, theta, nu)
    assert status == S.OK
    np.testing.assert_allclose(fast, solvers.min_norm_pinv(solvers.assemble_w(rows, gamma, theta), nu), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_structured_kernel_falls_back_where_w_or_s_is_near_rank_deficient(seed):
    rows, gamma, theta, nu = random_system(seed)
    cases = {
        "both slacks of a joint zero": (rows, _set(gamma, 2, 0.0), _set(theta, 2, 0.0)),
        "straight arm (singular J)": (
            np.vstack([ARM6.jacobian(np.zeros(6)), np.ones((1, 6))]), gamma, theta,
        ),
        "rank-deficient W (task row repeats a J row)": (np.vstack([rows[:2], rows[:1]]), gamma, theta),
        "tiny slacks (W rank deficient at its scale)": (rows, _set(gamma, 1, 1e-9), _set(theta, 1, 1e-9)),
    }
    for label, (c, g, t) in cases.items():
        status, _ = kernel_solve(c, g, t, nu)
        assert status == S.FALLBACK, label
    # and a joint pinned at one limit only (γ = 0, θ ≠ 0) is no reason to fall back
    status, fast = kernel_solve(rows, _set(gamma, 0, 0.0), theta, nu)
    assert status == S.OK
    pinned = _set(gamma, 0, 0.0)
    np.testing.assert_allclose(fast, solvers.min_norm_pinv(solvers.assemble_w(rows, pinned, theta), nu), rtol=0, atol=1e-10)


def _set(values, index, value):
    values = values.copy()
    values[index] = value
    return values


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("tiny", [1e-3, 1e-4, 1e-5])
def test_structured_kernel_agrees_with_pinv_for_slacks_near_zero(seed, tiny):
    rows, gamma, theta, nu = random_system(seed)
    gamma, theta = _set(gamma, 1, tiny), _set(theta, 4, -tiny)
    status, fast = kernel_solve(rows, gamma, theta, nu)
    expected = solvers.min_norm_pinv(solvers.assemble_w(rows, gamma, theta), nu)
    if status == S.OK:
        np.testing.assert_allclose(fast, expected, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(expected))))
    else:
        assert status == S.FALLBACK


# ---- controllers ------------------------------------------------------------------------------


def paper_fltve(**changes):
    settings = dict(dt=0.01, gain=0.1, limits=ConstantBand(PAPER_Q0, np.pi / 12), task=PostureTask())
    settings.update(changes)
    return FltveController(ARM6, PAPER_Q0, **settings)


@pytest.mark.parametrize("kind", ["fltve", "conventional"])
def test_divergence_keeps_the_last_good_state_and_names_the_unstable_gain(kind):
    path = PaperPath(ARM6.position(PAPER_Q0))
    if kind == "fltve":
        controller = paper_fltve(gain=0.6)  # far outside (0, ≈0.24)
    else:
        controller = ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.7)
    literal = LiteralStep(controller)
    with pytest.raises(DivergenceError) as caught:
        for k in range(5000):
            target = path.position(k * 0.01)
            controller.step(target)
            literal.step(target)
    assert caught.value.step == controller.step_index == literal.step_index
    assert "outside the stable range" in str(caught.value)
    np.testing.assert_allclose(controller.state, literal.state, rtol=0, atol=1e-10)


def test_bad_targets_raise_a_divergence_and_change_nothing():
    for controller in (paper_fltve(), ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.1)):
        controller.step(ARM6.position(PAPER_Q0))
        before = controller.state
        for target in ([np.nan, 0.0], [1.0, 2.0, 3.0]):
            with pytest.raises(DivergenceError, match="diverged at step 1 .*: desired point is not 2 finite numbers"):
                controller.step(np.array(target))
        np.testing.assert_array_equal(controller.state, before)
        assert controller.step_index == 1


def test_views_of_state_are_copies_not_live_buffers():
    controller = paper_fltve()
    q = controller.q
    state = controller.state
    returned = controller.step(ARM6.position(PAPER_Q0))
    np.testing.assert_array_equal(q, PAPER_Q0)
    np.testing.assert_array_equal(state[:6], PAPER_Q0)
    returned[:] = 0.0
    assert not np.allclose(controller.q, 0.0)
    np.testing.assert_allclose(controller.slack_upper, controller.state[6:12], rtol=0, atol=0)
