"""min_norm_structured against the literal W⁺ν and against what a minimum-norm solution must be.

Independent checks: the pseudo-inverse (SVD) as reference, the residual W x − ν, and the
orthogonality of x to W's null space (computed by scipy's SVD-based null_space).
"""

from __future__ import annotations

import mpmath as mp
import numpy as np
import pytest
from scipy.linalg import null_space

from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.solvers import assemble_w, min_norm_pinv, min_norm_structured
from fltve_lab.numerics.status import SCHUR_CONDITION_LIMIT, W_EIGEN_FLOOR

SEEDS = range(20)


def random_system(seed: int, n: int = 6, r: int = 3, slack_range=(0.2, 2.0)):
    rng = np.random.default_rng(seed)
    rows = rng.normal(size=(r, n))
    gamma = rng.uniform(*slack_range, size=n) * rng.choice([-1.0, 1.0], size=n)
    theta = rng.uniform(*slack_range, size=n) * rng.choice([-1.0, 1.0], size=n)
    nu = rng.normal(size=r + 2 * n)
    return rows, gamma, theta, nu


def reference(rows, gamma, theta, nu):
    return min_norm_pinv(assemble_w(rows, gamma, theta), nu)


def test_assemble_w_has_the_block_structure_of_9():
    rows = np.array([[1.0, 2.0], [3.0, 4.0]])
    w = assemble_w(rows, np.array([0.5, 0.25]), np.array([2.0, 3.0]))
    expected = np.array(
        [
            [1, 2, 0, 0, 0, 0],
            [3, 4, 0, 0, 0, 0],
            [1, 0, 1.0, 0, 0, 0],
            [0, 1, 0, 0.5, 0, 0],
            [-1, 0, 0, 0, 4, 0],
            [0, -1, 0, 0, 0, 6],
        ],
        dtype=float,
    )
    np.testing.assert_array_equal(w, expected)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("shape", [(6, 3), (6, 2), (12, 3), (3, 1), (25, 4)])
def test_structured_equals_pinv_on_random_full_rank_systems(seed, shape):
    n, r = shape
    rows, gamma, theta, nu = random_system(seed, n, r)
    np.testing.assert_allclose(min_norm_structured(rows, gamma, theta, nu), reference(rows, gamma, theta, nu), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_full_row_rank_solution_solves_w_exactly_and_has_minimum_norm(seed):
    rows, gamma, theta, nu = random_system(seed)
    w = assemble_w(rows, gamma, theta)
    assert np.linalg.matrix_rank(w) == w.shape[0]  # 15 rows, 18 columns: a 3-dim null space
    x = min_norm_structured(rows, gamma, theta, nu)
    np.testing.assert_allclose(w @ x, nu, rtol=0, atol=1e-12)
    null = null_space(w)
    assert null.shape == (18, 3)
    np.testing.assert_allclose(null.T @ x, np.zeros(3), rtol=0, atol=1e-12)
    # Any other solution x + N c is longer.
    other = x + null @ np.array([1e-3, -2e-3, 5e-4])
    np.testing.assert_allclose(w @ other, nu, rtol=0, atol=1e-12)
    assert np.linalg.norm(other) > np.linalg.norm(x)


@pytest.mark.parametrize("seed", SEEDS)
@pytest.mark.parametrize("tiny", [1e-3, 1e-5, 1e-7, 1e-9, 1e-12, 1e-40, 1e-200])
def test_slacks_near_zero_agree_with_pinv(seed, tiny):
    rows, gamma, theta, nu = random_system(seed)
    gamma[1] = tiny  # joint 2 nearly at its upper limit
    theta[3] = -tiny  # joint 4 nearly at its lower limit
    gamma[5] = theta[5] = tiny  # joint 6 squeezed from both sides (a band of width ≈ 0)
    structured = min_norm_structured(rows, gamma, theta, nu)
    assert np.all(np.isfinite(structured))
    expected = reference(rows, gamma, theta, nu)
    # Tiny slacks make ż large (γ̇ ~ 1/γ), so agreement is to 1e-10 of the solution's size.
    np.testing.assert_allclose(structured, expected, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(expected))))


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("tiny", [1e-4, 1e-5, 1e-6])
def test_near_zero_slacks_structured_is_at_least_as_accurate_as_pinv(seed, tiny):
    # Against a 50-digit solution of W Wᵀ y = ν, x = Wᵀ y (W has full row rank here).
    rows, gamma, theta, nu = random_system(seed)
    gamma[1] = theta[5] = gamma[5] = tiny
    w = assemble_w(rows, gamma, theta)
    with mp.workdps(50):
        big = mp.matrix(w.tolist())
        exact = np.array([float(v) for v in big.T * mp.lu_solve(big * big.T, mp.matrix(nu.tolist()))])
    structured_error = np.max(np.abs(min_norm_structured(rows, gamma, theta, nu) - exact))
    pinv_error = np.max(np.abs(reference(rows, gamma, theta, nu) - exact))
    assert structured_error <= max(2 * pinv_error, 1e-13 * np.max(np.abs(exact))), (structured_error, pinv_error)


@pytest.mark.parametrize("seed", SEEDS)
def test_slacks_exactly_zero_agree_with_pinv(seed):
    rows, gamma, theta, nu = random_system(seed)
    gamma[0] = 0.0  # at the upper limit: γ̇ row has no γ, w_0 = 0
    theta[2] = 0.0
    gamma[4] = theta[4] = 0.0  # both slacks zero: det M_4 = 0, the fallback
    np.testing.assert_allclose(
        min_norm_structured(rows, gamma, theta, nu), reference(rows, gamma, theta, nu), rtol=0, atol=1e-10
    )


def test_tiny_but_well_conditioned_schur_complement_falls_back():
    # S = 4θ² ≈ 3.6e-145 has cond 1, yet W has a singular value ~1e-73 that pinv discards:
    # only the scale test (λ_min(S) vs ‖W‖_F²) catches it.
    rows, gamma, theta, nu = np.array([[1.0]]), np.array([1e-12]), np.array([9.45457477e-74]), np.ones(3)
    np.testing.assert_allclose(min_norm_structured(rows, gamma, theta, nu), reference(rows, gamma, theta, nu), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_singular_jacobian_of_the_straight_arm_agrees_with_pinv(seed):
    arm = PlanarArm([1.0] * 6)
    _, jacobian = arm.position_and_jacobian(np.zeros(6))  # straight: J's first row is zero
    assert np.linalg.matrix_rank(jacobian) == 1
    rng = np.random.default_rng(seed)
    rows = np.vstack([jacobian, np.ones((1, 6))])
    gamma, theta = rng.uniform(0.2, 2, size=6), rng.uniform(0.2, 2, size=6)
    nu = rng.normal(size=3 + 12)
    structured = min_norm_structured(rows, gamma, theta, nu)
    np.testing.assert_allclose(structured, reference(rows, gamma, theta, nu), rtol=0, atol=1e-10)
    # The least-squares optimality condition Wᵀ(W x − ν) = 0 holds although W x ≠ ν.
    w = assemble_w(rows, gamma, theta)
    np.testing.assert_allclose(w.T @ (w @ structured - nu), np.zeros(18), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", SEEDS)
def test_rank_deficient_w_agrees_with_pinv_and_is_orthogonal_to_the_null_space(seed):
    rng = np.random.default_rng(seed)
    jacobian = rng.normal(size=(2, 6))
    rows = np.vstack([jacobian, jacobian[0] * 2.0])  # the task row repeats a tracking row
    gamma, theta = rng.uniform(0.2, 2, size=6), rng.uniform(0.2, 2, size=6)
    nu = rng.normal(size=15)
    w = assemble_w(rows, gamma, theta)
    assert np.linalg.matrix_rank(w) == 14
    structured = min_norm_structured(rows, gamma, theta, nu)
    np.testing.assert_allclose(structured, reference(rows, gamma, theta, nu), rtol=0, atol=1e-10)
    null = null_space(w)
    np.testing.assert_allclose(null.T @ structured, np.zeros(null.shape[1]), rtol=0, atol=1e-10)


def test_nearly_singular_schur_complement_just_beyond_the_limit_still_agrees():
    # cond(S) slightly above the limit: the fallback; slightly below: the Schur solve. Both agree.
    rng = np.random.default_rng(7)
    base = rng.normal(size=(2, 6))
    gamma, theta = np.full(6, 1.0), np.full(6, 1.0)
    nu = rng.normal(size=2 + 12)
    for eps in (1e-2, 1e-3, 3e-4, 1e-4):
        rows = np.vstack([base[0], base[0] + eps * base[1]])
        weight = 16 * gamma**2 * theta**2 / (4 * gamma**2 + 4 * theta**2 + 16 * gamma**2 * theta**2)
        cond = np.linalg.cond((rows * weight) @ rows.T)
        structured = min_norm_structured(rows, gamma, theta, nu)
        expected = reference(rows, gamma, theta, nu)
        # accuracy of either route degrades like eps·cond(W); cond(W)² ≈ cond(S) here
        np.testing.assert_allclose(structured, expected, rtol=0, atol=1e-14 * cond, err_msg=f"cond(S) = {cond:.3g}")


def test_thresholds_are_what_the_docstrings_say():
    assert SCHUR_CONDITION_LIMIT == 1e6
    assert W_EIGEN_FLOOR == 1e-12
