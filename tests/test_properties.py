"""Property-based tests (hypothesis) of the W⁺ν solvers and the two controllers.

* The structured solver equals the literal pseudo-inverse wherever W has full row rank, judged
  by an SVD computed here (not by the solver's own test), to a tolerance scaled by cond(W)².
* Where W is exactly rank deficient (more constraints than joints, a singular Jacobian, a joint
  with both slacks zero) the structured solver is finite and falls back to the same W⁺ν.
* Random joints, bands (width 0 included), slacks (0 included), gains, sampling gaps and
  targets (far outside the workspace included) give finite states or a DivergenceError with a
  message, after which the controller still holds its last good state.
* A controller whose every layer is already satisfied does not move (zero velocity at the task).
"""

from __future__ import annotations


import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.errors import ConfigurationError, DivergenceError, FltveError
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.literal import LiteralStep
from fltve_lab.model.solvers import assemble_w, min_norm_pinv, min_norm_structured
from fltve_lab.model.tasks import PostureTask

# Generous enough to find edge cases, small enough that the file runs in a few seconds.
SOLVER_SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
CONTROLLER_SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

FULL_RANK_CONDITION = 1e6
"""Above this cond(W) we call W numerically rank deficient and assert no agreement."""

EPS = np.finfo(float).eps

finite = st.floats(-3.0, 3.0, allow_nan=False, allow_infinity=False)
# Slacks: exact zeros are the interesting edge (a joint pinned at a limit), so draw them often.
slack = st.one_of(st.just(0.0), st.floats(-2.0, 2.0, allow_nan=False), st.floats(-1e-4, 1e-4, allow_nan=False))


@st.composite
def deficient_systems(draw):
    """(C, γ, θ, ν) whose W is exactly rank deficient by construction.

    One of: more constraint rows than joints, two dependent rows (a singular Jacobian, e.g.
    a straight arm), or a joint with both slacks exactly zero (a band of width 0).
    """
    n = draw(st.integers(1, 6))
    kind = draw(st.sampled_from(["more rows than joints", "dependent rows", "both slacks zero"]))
    r = n + draw(st.integers(1, 2)) if kind == "more rows than joints" else draw(st.integers(1 if kind != "dependent rows" else 2, n + 1))
    rows = draw(arrays(float, (r, n), elements=finite))
    gamma = draw(arrays(float, n, elements=slack))
    theta = draw(arrays(float, n, elements=slack))
    if kind == "dependent rows":
        rows[-1] = rows[0] * draw(st.floats(-2, 2))
    elif kind == "both slacks zero":
        joint = draw(st.integers(0, n - 1))
        gamma[joint] = theta[joint] = 0.0
    nu = draw(arrays(float, r + 2 * n, elements=finite))
    return rows, gamma, theta, nu


@st.composite
def generic_systems(draw):
    """(C, γ, θ, ν) that are full rank almost surely, with hypothesis choosing the hard parts.

    Entries come from a seeded normal draw (so C is generic), while hypothesis picks the sizes,
    the scale of C (down to nearly singular), per joint which slack is exactly zero (a joint at
    its upper or lower limit; never both, which would drop the rank) and tiny slack scales.
    """
    n = draw(st.integers(1, 8))
    r = draw(st.integers(1, n))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    rows = rng.normal(size=(r, n)) * draw(st.sampled_from([1.0, 1e-2, 10.0]))
    slack_scale = draw(st.sampled_from([1.0, 1e-1, 1e-3]))
    gamma = rng.normal(size=n) * slack_scale
    theta = rng.normal(size=n) * slack_scale
    pinned = draw(arrays(np.int8, n, elements=st.sampled_from([0, 1, 2])))  # 1: γ = 0, 2: θ = 0
    gamma[pinned == 1] = 0.0
    theta[pinned == 2] = 0.0
    nu = rng.normal(size=r + 2 * n)
    return rows, gamma, theta, nu


@SOLVER_SETTINGS
@given(generic_systems())
def test_structured_equals_pinv_where_w_has_full_rank(system):
    rows, gamma, theta, nu = system
    w = assemble_w(rows, gamma, theta)
    sigma = np.linalg.svd(w, compute_uv=False)  # W is (r + 2n) × 3n with r ≤ n: wide or square
    full_row_rank = sigma.size == w.shape[0] and sigma[-1] > 0
    assume(full_row_rank)
    condition = sigma[0] / sigma[-1]
    assume(condition < FULL_RANK_CONDITION)

    structured = min_norm_structured(rows, gamma, theta, nu)
    reference = min_norm_pinv(w, nu)
    # The structured path solves normal equations (Schur complement): its error grows like
    # cond(W)², the SVD's like cond(W). 1e3 ε cond² is a loose bound that still catches a
    # wrong formula by many orders of magnitude.
    scale = np.linalg.norm(reference) + np.linalg.norm(nu) / sigma[0]
    tolerance = 1e3 * EPS * condition**2 * scale
    np.testing.assert_allclose(structured, reference, rtol=0, atol=tolerance)
    # Full row rank: W ż = ν holds exactly, a check that does not trust the pseudo-inverse.
    np.testing.assert_allclose(w @ structured, nu, rtol=0, atol=1e3 * EPS * condition * sigma[0] * scale)


@SOLVER_SETTINGS
@given(deficient_systems())
def test_structured_falls_back_to_pinv_where_w_is_rank_deficient(system):
    rows, gamma, theta, nu = system
    w = assemble_w(rows, gamma, theta)
    assert np.linalg.matrix_rank(w) < w.shape[0]  # the construction did cost W its full row rank
    structured = min_norm_structured(rows, gamma, theta, nu)
    assert structured.shape == (w.shape[1],)
    assert np.all(np.isfinite(structured))
    # Exactly deficient W has no unique solution: the structured solver must detect it and
    # return the same minimum-norm least-squares solution as the literal W⁺ν.
    np.testing.assert_allclose(structured, min_norm_pinv(w, nu), rtol=1e-9, atol=1e-9 * (1 + np.linalg.norm(nu)))


@st.composite
def controller_cases(draw):
    n = draw(st.integers(2, 6))
    q0 = draw(arrays(float, n, elements=st.floats(-np.pi, np.pi, allow_nan=False)))
    width = draw(st.one_of(st.just(0.0), st.floats(0.0, np.pi / 2)))
    # The start may sit outside its band (a band shrunk under a running arm).
    centre = q0 + draw(arrays(float, n, elements=st.floats(-0.3, 0.3)))
    slack0 = draw(st.one_of(st.just(0.0), st.floats(0.0, 2.0)))
    gain = draw(st.floats(1e-3, 0.4))  # beyond the stable range (≈ 0.24) on purpose
    dt = draw(st.sampled_from([1e-3, 1e-2, 1e-1]))
    # Targets from 1 mm to far outside the reach (n metres) of the arm.
    offset = draw(arrays(float, 2, elements=st.floats(-3.0 * n, 3.0 * n)))
    return dict(
        n=n, q0=q0, width=width, centre=centre, slack0=slack0, gain=gain, dt=dt, offset=offset,
        posture=draw(st.booleans()), solver=draw(st.sampled_from(["structured", "pinv"])),
    )


STEPS = 25


def run_steps(controller, target: np.ndarray, steps: int = STEPS) -> DivergenceError | None:
    """Step towards ``target``; check every state is finite and a failure keeps the last good one."""
    for _ in range(steps):
        before = controller.state
        index = controller.step_index
        try:
            q = controller.step(target)
        except FltveError as error:
            assert isinstance(error, DivergenceError), repr(error)
            assert str(error).startswith(f"diverged at step {index} (t = ")
            assert error.reason
            np.testing.assert_array_equal(controller.state, before)
            assert controller.step_index == index
            return error
        assert np.all(np.isfinite(q))
        assert np.all(np.isfinite(controller.state))
        assert controller.step_index == index + 1
    return None


@CONTROLLER_SETTINGS
@given(controller_cases())
def test_fltve_gives_finite_states_or_a_clear_divergence(case):
    arm = PlanarArm([1.0] * case["n"])
    settings = dict(
        dt=case["dt"], gain=case["gain"], limits=ConstantBand(case["centre"], case["width"]),
        task=PostureTask() if case["posture"] else None, solver=case["solver"],
    )
    if case["slack0"] == 0:
        # A zero slack is a fixed point that would pin its joint: refused with a clear error.
        with pytest.raises(ConfigurationError, match="must be nonzero"):
            FltveController(arm, case["q0"], slack0=0.0, **settings)
        return
    controller = FltveController(arm, case["q0"], slack0=case["slack0"], **settings)
    target = arm.position(case["q0"]) + case["offset"]
    run_steps(controller, target)
    controller.reset()
    np.testing.assert_array_equal(controller.q, case["q0"])
    assert controller.step_index == 0


@CONTROLLER_SETTINGS
@given(controller_cases())
def test_conventional_gives_finite_states_or_a_clear_divergence(case):
    arm = PlanarArm([1.0] * case["n"])
    controller = ConventionalController(arm, case["q0"], dt=case["dt"], gain=case["gain"])
    run_steps(controller, arm.position(case["q0"]) + case["offset"])
    controller.reset()
    np.testing.assert_array_equal(controller.q, case["q0"])


@CONTROLLER_SETTINGS
@given(
    q0=arrays(float, 4, elements=st.floats(-np.pi, np.pi)),
    width=st.floats(0.01, 1.0),
    gain=st.floats(0.01, 0.2),
    solver=st.sampled_from(["structured", "pinv"]),
)
def test_fltve_at_its_equilibrium_does_not_move(q0, width, gain, solver):
    # Target met, band centred on q0, slacks at the ZND equilibrium γ² = q⁺ − q, θ² = q − q⁻,
    # joint sum held: ν = 0, so ż = 0 and every later state equals z(t₀) up to rounding.
    # Rounding in ν (~eps) is amplified by cond(W) of the system the controller solves, W of (9)
    # with C = [J; A], not by cond(J): q0 = [1, 0, 2.8e-12, 1] has cond(J) ≈ 6 but cond(W) ≈ 6e12.
    arm = PlanarArm([1.0] * 4)
    controller = FltveController(
        arm, q0, dt=0.01, gain=gain, limits=ConstantBand(q0, width), task=PostureTask(),
        slack0=np.sqrt(width), solver=solver,
    )
    start = controller.state
    condition = equilibrium_condition(arm, q0, width)
    assume(condition < 1e10)  # beyond, see test_near_a_task_singularity_rounding_is_amplified_by_cond_w_only
    for _ in range(10):
        controller.step(arm.position(q0))
    # Measured: drift ≤ 0.75 eps cond(W) over the 10 steps; a wrong equilibrium (ν ≠ 0 by 1e-3)
    # would move ~1e-4 a step.
    np.testing.assert_allclose(controller.state, start, rtol=0, atol=1e-13 + 100 * EPS * condition)


def equilibrium_condition(arm: PlanarArm, q0: np.ndarray, width: float) -> float:
    """cond(W) at z(t₀) of the equilibrium tests: C = [J; A], γ = θ = √width."""
    rows = np.vstack([arm.jacobian(q0), PostureTask().matrices(0.0, q0.size)[0]])
    slack0 = np.full(q0.size, np.sqrt(width))
    return float(np.linalg.cond(assemble_w(rows, slack0, slack0)))


@pytest.mark.parametrize("solver", ["structured", "pinv"])
@pytest.mark.parametrize("offset", [0.0, 1e-14, 2.8e-12, 1e-9, 1e-6, 1e-3])
def test_near_a_task_singularity_rounding_is_amplified_by_cond_w_only(offset, solver):
    # The decision: near a task singularity (here [J; A] loses rank as q3 → 0 with q2 = 0)
    # the controller keeps solving the exact minimum-norm ż = W⁺ν of (10), with numpy's pinv
    # cutoff (σ < 1e-15 σ_max dropped) and no damping, so it stays equal to the literal solution
    # the tests compare against. At the equilibrium (ν = rounding only) that moves the state
    # by at most ~eps cond(W) a step: 1.5e-6 rad over 10 steps at cond(W) = 6.5e12, and nothing
    # once cond(W) passes the cutoff (a truly singular C: the direction is dropped).
    arm = PlanarArm([1.0] * 4)
    q0 = np.array([1.0, 0.0, offset, 1.0])
    width = 0.5
    controller = FltveController(
        arm, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, width), task=PostureTask(),
        slack0=np.sqrt(width), solver=solver,
    )
    start = controller.state
    condition = equilibrium_condition(arm, q0, width)
    for _ in range(10):
        controller.step(arm.position(q0))
    drift = np.max(np.abs(controller.state - start))
    assert drift <= 10 * EPS * min(condition, 1 / EPS) + 1e-13
    if condition > 1e15:  # beyond pinv's cutoff: the singular direction is dropped, no amplification
        assert drift <= 1e-13


@CONTROLLER_SETTINGS
@given(controller_cases())
def test_compiled_step_agrees_with_the_printed_step_from_random_starts(case):
    # From the same random start the compiled step and the step as printed (literal pinv)
    # agree state by state while the run lasts. Over long runs towards an unreachable target
    # the closed loop itself amplifies rounding (a 1e-12 change of q0 grows to 0.3 rad in 200
    # steps), so the comparison is short and scaled by how far the run has gone.
    arm = PlanarArm([1.0] * case["n"])
    target = arm.position(case["q0"]) + case["offset"]
    assume(case["slack0"] != 0)  # refused at construction (see the test above)
    controller = FltveController(
        arm, case["q0"], dt=case["dt"], gain=case["gain"],
        limits=ConstantBand(case["centre"], case["width"]),
        task=PostureTask() if case["posture"] else None,
        slack0=case["slack0"],
    )
    literal = LiteralStep(controller)
    for _ in range(10):
        try:
            controller.step(target)
        except DivergenceError:
            break
        literal.step(target)
        np.testing.assert_allclose(controller.state, literal.state, rtol=1e-7, atol=1e-9)
