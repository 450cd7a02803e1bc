"""The compiled fast path against the numpy path and the literal pinv: kernels, steps, whole runs.

Kernels are checked one by one against independent numpy computations; the controllers with
backend="fast" against backend="numpy" (and solver="pinv") state by state, including the
divergence behaviour.
"""

from __future__ import annotations

import numpy as np
import pytest

from fltve_lab import controllers as numpy_controllers
from fltve_lab import solvers
from fltve_lab.controllers import ConventionalController, FltveController
from fltve_lab.disturbances import Disturbance
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.fast import kernels as K
from fltve_lab.kinematics import PlanarArm
from fltve_lab.limits import ConstantBand, OscillatingBand, ShrinkingBand
from fltve_lab.paths import BackwardDifference, CirclePath, PaperPath
from fltve_lab.robots import load_robot
from fltve_lab.tasks import CoupleJointsTask, LockJointTask, PostureTask

PAPER_Q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
ARM6 = PlanarArm([1.0] * 6)


# ---- kernels ------------------------------------------------------------------------------


def test_kernel_constants_match_the_numpy_path():
    assert K.SCHUR_CONDITION_LIMIT == solvers.SCHUR_CONDITION_LIMIT
    assert K.W_EIGEN_FLOOR == solvers.W_EIGEN_FLOOR
    assert K.EXPLOSION_LIMIT == numpy_controllers.EXPLOSION_LIMIT
    assert K.MAX_STEP_CHANGE == numpy_controllers.MAX_STEP_CHANGE


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("n", [2, 6, 13])
def test_planar_kinematics_kernel_matches_planar_arm(seed, n):
    rng = np.random.default_rng(seed)
    arm = PlanarArm(rng.uniform(0.3, 1.5, size=n))
    q = rng.uniform(-np.pi, np.pi, size=n)
    position, jacobian = np.zeros(2), np.zeros(2 * n)
    K.planar_kinematics(np.array(arm.link_lengths), q, position, jacobian)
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
        K.backward_difference(sample, history, min(k, 3), 0.01, rate)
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
    got = K.symmetric_condition(s.ravel().copy(), r, work)
    # Near the 1e6 fallback limit (within a factor 10) Jacobi gives numpy's value to 1e-9; away
    # from it the closed form (r ≤ 3) is good to ~eps·cond, which cannot change the decision.
    if 2e5 < expected < 5e6:
        np.testing.assert_allclose(got, expected, rtol=1e-9)
    elif expected < 1e8:
        np.testing.assert_allclose(got, expected, rtol=max(1e-12, 1e-12 * expected))
    assert (got <= K.SCHUR_CONDITION_LIMIT) == (expected <= K.SCHUR_CONDITION_LIMIT)


def test_symmetric_condition_of_singular_and_zero_matrices_is_inf_and_nan_like_numpy():
    work = np.zeros(9)
    singular = np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]])
    assert K.symmetric_condition(singular.ravel(), 3, work) > 1e15
    assert np.isnan(K.symmetric_condition(np.zeros(9), 3, work))
    assert np.isnan(K.symmetric_condition(np.zeros(4), 2, np.zeros(4)))
    assert K.symmetric_condition(np.array([2.0, 0.0, 0.0, 0.0]), 2, np.zeros(4)) == np.inf


@pytest.mark.parametrize("r", [2, 3])
def test_cheap_condition_bounds_never_pass_a_matrix_the_exact_test_rejects(r):
    # certainly_well_conditioned may only say True where the exact extremes would pass both the
    # condition limit and the floor, so skipping them cannot change a fallback decision.
    rng = np.random.default_rng(r)
    limit = K.SCHUR_CONDITION_LIMIT
    passed = 0
    for log_cond in np.linspace(0, 9, 400):
        basis, _ = np.linalg.qr(rng.normal(size=(r, r)))
        scale = 10.0 ** rng.uniform(-8, 3)
        eigenvalues = scale * np.geomspace(1.0, 10.0**-log_cond, r)
        s = (basis * eigenvalues) @ basis.T
        singular = np.linalg.svd(s, compute_uv=False)
        for floor in (0.0, singular[-1] / 3, singular[-1], singular[-1] * 3):
            if K.certainly_well_conditioned(s.ravel().copy(), r, floor):
                passed += 1
                assert singular[0] / singular[-1] <= limit and singular[-1] >= floor, (log_cond, floor)
    assert passed > 100  # and it does decide the common, well-conditioned case
    assert not K.certainly_well_conditioned(np.zeros(r * r), r, 0.0)
    assert not K.certainly_well_conditioned(-np.eye(r).ravel(), r, 0.0)


def kernel_solve(rows, gamma, theta, nu):
    """structured_min_norm kernel on fresh buffers; returns (status, ż)."""
    r, n = rows.shape
    out = np.zeros(3 * n)
    status = K.structured_min_norm(
        rows.ravel().copy(), r, n, gamma.copy(), theta.copy(), nu.copy(), out,
        np.zeros(n), np.zeros(n), np.zeros(r * r), np.zeros(r * r), np.zeros(r), np.zeros(n),
    )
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
def test_structured_kernel_equals_numpy_structured_and_pinv(seed, shape):
    n, r = shape
    rows, gamma, theta, nu = random_system(seed, n, r)
    status, fast = kernel_solve(rows, gamma, theta, nu)
    assert status == K.OK
    np.testing.assert_allclose(fast, solvers.min_norm_structured(rows, gamma, theta, nu), rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast, solvers.min_norm_pinv(solvers.assemble_w(rows, gamma, theta), nu), rtol=0, atol=1e-10)


@pytest.mark.parametrize("seed", range(10))
def test_structured_kernel_falls_back_exactly_where_numpy_does(seed):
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
        assert status == K.FALLBACK, label
    # and a joint pinned at one limit only (γ = 0, θ ≠ 0) is no reason to fall back
    status, fast = kernel_solve(rows, _set(gamma, 0, 0.0), theta, nu)
    assert status == K.OK
    np.testing.assert_allclose(fast, solvers.min_norm_structured(rows, _set(gamma, 0, 0.0), theta, nu), rtol=0, atol=1e-10)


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
    if status == K.OK:
        np.testing.assert_allclose(fast, expected, rtol=0, atol=1e-10 * max(1.0, np.max(np.abs(expected))))
    else:
        assert status == K.FALLBACK


# ---- controllers: fast vs numpy vs pinv -----------------------------------------------------


def paper_fltve(backend, *, solver="structured", **changes):
    settings = dict(dt=0.01, gain=0.1, limits=ConstantBand(PAPER_Q0, np.pi / 12), task=PostureTask())
    settings.update(changes)
    return FltveController(ARM6, PAPER_Q0, solver=solver, backend=backend, **settings)


def run(controller, path, steps, dt):
    states = [controller.state]
    for k in range(steps):
        controller.step(path.position(k * dt))
        states.append(controller.state)
    return np.array(states)


def test_fast_backend_is_used_by_default_and_numpy_on_request():
    assert paper_fltve("fast")._fast is not None
    assert paper_fltve("numpy")._fast is None
    assert paper_fltve("fast", solver="pinv")._fast is None  # the literal reference stays numpy
    assert ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.1)._fast is not None
    with pytest.raises(ConfigurationError, match="unknown backend 'gpu'; choose one of: fast, numpy"):
        paper_fltve("gpu")


def test_full_paper_run_fast_equals_numpy_equals_pinv():
    path = PaperPath(ARM6.position(PAPER_Q0))
    steps = 8000  # the paper's 80 s at ι = 0.01 s
    fast = run(paper_fltve("fast"), path, steps, 0.01)
    numpy = run(paper_fltve("numpy"), path, steps, 0.01)
    np.testing.assert_allclose(fast, numpy, rtol=0, atol=1e-10)
    pinv = run(paper_fltve("numpy", solver="pinv"), path, 2000, 0.01)
    np.testing.assert_allclose(fast[:2001], pinv, rtol=0, atol=1e-10)


def test_full_paper_run_conventional_fast_equals_numpy():
    path = PaperPath(ARM6.position(PAPER_Q0))
    runs = [run(ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.1, backend=b), path, 8000, 0.01) for b in ("fast", "numpy")]
    np.testing.assert_allclose(runs[0], runs[1], rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "label, changes",
    [
        ("no posture task", dict(task=None)),
        ("euler start-up", dict(startup="euler")),
        ("Euler formula", dict(formula="euler", gain=0.05)),
        ("conventional formula", dict(formula="conventional")),
        ("shrinking band", dict(limits=ShrinkingBand(PAPER_Q0, np.pi / 12, np.pi / 24, time_constant=2.0))),
        ("oscillating band", dict(limits=OscillatingBand(PAPER_Q0, np.pi / 12, np.pi / 48, period=3.0))),
        ("lock a joint", dict(task=LockJointTask(2))),
        ("couple joints", dict(task=CoupleJointsTask(0, 1, 0.5))),
        ("tight band at ι = 0.1", dict(dt=0.1, limits=ConstantBand(PAPER_Q0, np.deg2rad(3.0)))),
    ],
)
def test_fast_equals_numpy_beyond_the_common_case(label, changes):
    # 1e-10 wherever the literal pinv meets that too; where the run drives a slack through zero
    # (W nearly singular) rounding grows for every implementation, and the fast path must stay
    # as close to numpy's structured path as the literal pinv does.
    dt = changes.get("dt", 0.01)
    path = PaperPath(ARM6.position(PAPER_Q0))
    fast = run(paper_fltve("fast", **changes), path, 1500, dt)
    numpy = run(paper_fltve("numpy", **changes), path, 1500, dt)
    pinv = run(paper_fltve("numpy", solver="pinv", **changes), path, 1500, dt)
    fast_gap = np.max(np.abs(fast - numpy), axis=1)
    pinv_gap = np.max(np.abs(pinv - numpy), axis=1)
    assert np.all(fast_gap <= np.maximum(1e-10, 10 * pinv_gap)), (label, np.max(fast_gap), np.max(pinv_gap))


def test_where_slacks_graze_zero_fast_is_as_close_to_numpy_as_pinv_is():
    # A fast circle against a shrinking band drives slacks to ~1e-3: W is then so ill-conditioned
    # that rounding differences grow along the run, and no two exact implementations agree to
    # 1e-10 (numpy's structured and pinv part by ~1 after 6 s). The fast path must be no
    # further from numpy's structured path than the literal pinv is.
    path = CirclePath(ARM6.position(PAPER_Q0), radius=0.4, period=6.0)
    changes = dict(limits=ShrinkingBand(PAPER_Q0, np.pi / 12, np.pi / 24, time_constant=2.0))
    fast = run(paper_fltve("fast", **changes), path, 300, 0.01)
    numpy = run(paper_fltve("numpy", **changes), path, 300, 0.01)
    pinv = run(paper_fltve("numpy", solver="pinv", **changes), path, 300, 0.01)
    assert np.min(np.abs(numpy[:, 6:])) < 1e-3  # the case is what it claims to be
    fast_gap = np.max(np.abs(fast - numpy), axis=1)
    pinv_gap = np.max(np.abs(pinv - numpy), axis=1)
    assert np.all(fast_gap <= 10 * pinv_gap + 1e-12), np.max(fast_gap / (pinv_gap + 1e-12))


def test_fast_equals_numpy_through_pinocchio_kinematics():
    robot = load_robot("arm7")
    kinematics = robot.kinematics
    q0 = robot.q0
    path = CirclePath(kinematics.position(q0), radius=0.05, period=4.0, basis=np.eye(2, 3))
    states = []
    for backend in ("fast", "numpy"):
        controller = FltveController(
            kinematics, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, 0.5), task=None, backend=backend
        )
        assert (controller._fast is not None) == (backend == "fast")
        states.append(run(controller, path, 300, 0.01))
    np.testing.assert_allclose(states[0], states[1], rtol=0, atol=1e-10)


def test_settings_changed_between_steps_take_effect_identically():
    path = PaperPath(ARM6.position(PAPER_Q0))
    traces = []
    for backend in ("fast", "numpy"):
        controller = paper_fltve(backend)
        states = []
        for k in range(900):
            if k == 200:
                controller.gain = 0.05
            if k == 300:
                controller.task = None
            if k == 400:
                controller.task = PostureTask()
            if k == 500:
                controller.limits = ConstantBand(PAPER_Q0, np.pi / 8)
            if k == 600:
                controller.reset()
            controller.step(path.position(controller.time))
            states.append(controller.state)
        traces.append(np.array(states))
    np.testing.assert_allclose(traces[0], traces[1], rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", ["fltve", "conventional"])
def test_disturbances_give_the_same_noisy_run_on_both_backends(kind):
    # Same seeded generator, same draws in the same order (q̂, then w): identical runs.
    path = PaperPath(ARM6.position(PAPER_Q0))
    traces = []
    for backend in ("fast", "numpy"):
        disturbance = Disturbance(joint_noise_std=1e-4, nu_noise_std=1e-3, nu_constant=2e-3, nu_periodic_amplitude=1e-3, seed=5)
        if kind == "fltve":
            controller = paper_fltve(backend, disturbance=disturbance)
        else:
            controller = ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.1, disturbance=disturbance, backend=backend)
        assert (controller._fast is not None) == (backend == "fast")
        traces.append(run(controller, path, 1000, 0.01))
        controller.reset()  # restarts the noise sequence too
        np.testing.assert_allclose(run(controller, path, 1000, 0.01), traces[-1], rtol=0, atol=0)
    np.testing.assert_allclose(traces[0], traces[1], rtol=0, atol=1e-10)


def test_switching_to_pinv_or_a_disturbance_mid_run_hands_over_to_numpy_seamlessly():
    path = PaperPath(ARM6.position(PAPER_Q0))
    traces = []
    for backend in ("fast", "numpy"):
        controller = paper_fltve(backend)
        states = []
        for k in range(400):
            if k == 100:
                controller.solver = "pinv"
            if k == 200:
                controller.solver = "structured"
                controller.disturbance = Disturbance(nu_constant=0.01)
            controller.step(path.position(controller.time))
            states.append(controller.state)
        traces.append(np.array(states))
    np.testing.assert_allclose(traces[0], traces[1], rtol=0, atol=1e-10)


def test_singular_start_straight_arm_falls_back_like_numpy():
    # q = 0: a straight arm, J of rank 1, so the first steps take the pinv fallback inside the
    # fast step. The start is a bifurcation (which way to bend), so rounding grows for every
    # implementation afterwards: 1e-10 for the first 100 steps, then as close as pinv is.
    q0 = np.zeros(6)
    path = CirclePath(ARM6.position(q0), radius=0.3, period=5.0)
    traces = []
    for backend, solver in (("fast", "structured"), ("numpy", "structured"), ("numpy", "pinv")):
        controller = FltveController(
            ARM6, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, 0.6), task=PostureTask(), backend=backend, solver=solver
        )
        traces.append(run(controller, path, 300, 0.01))
    fast, numpy, pinv = traces
    np.testing.assert_allclose(fast[:100], numpy[:100], rtol=0, atol=1e-10)
    fast_gap = np.max(np.abs(fast - numpy), axis=1)
    pinv_gap = np.max(np.abs(pinv - numpy), axis=1)
    assert np.all(fast_gap <= np.maximum(1e-10, 10 * pinv_gap))


@pytest.mark.parametrize("kind", ["fltve", "conventional"])
def test_divergence_is_identical_same_step_same_message_same_last_state(kind):
    path = PaperPath(ARM6.position(PAPER_Q0))
    outcomes = []
    for backend in ("fast", "numpy"):
        if kind == "fltve":
            controller = paper_fltve(backend, gain=0.6)  # far outside (0, ≈0.24)
        else:
            controller = ConventionalController(ARM6, PAPER_Q0, dt=0.01, gain=0.7, backend=backend)
        with pytest.raises(DivergenceError) as caught:
            for k in range(5000):
                controller.step(path.position(k * 0.01))
        outcomes.append((caught.value.step, str(caught.value), controller.state, controller.step_index))
    (step_fast, message_fast, state_fast, index_fast), (step_numpy, message_numpy, state_numpy, index_numpy) = outcomes
    assert step_fast == step_numpy and index_fast == index_numpy == step_fast
    assert message_fast == message_numpy
    assert "outside the stable range" in message_fast
    np.testing.assert_allclose(state_fast, state_numpy, rtol=0, atol=1e-10)


def test_bad_targets_raise_the_same_error_and_change_nothing():
    for backend in ("fast", "numpy"):
        controller = paper_fltve(backend)
        controller.step(ARM6.position(PAPER_Q0))
        before = controller.state
        for target in ([np.nan, 0.0], [1.0, 2.0, 3.0]):
            with pytest.raises(DivergenceError, match="diverged at step 1 .*: desired point is not 2 finite numbers"):
                controller.step(np.array(target))
        np.testing.assert_array_equal(controller.state, before)
        assert controller.step_index == 1


def test_views_of_state_are_copies_not_live_buffers():
    controller = paper_fltve("fast")
    q = controller.q
    state = controller.state
    returned = controller.step(ARM6.position(PAPER_Q0))
    np.testing.assert_array_equal(q, PAPER_Q0)
    np.testing.assert_array_equal(state[:6], PAPER_Q0)
    returned[:] = 0.0
    assert not np.allclose(controller.q, 0.0)
    np.testing.assert_allclose(controller.slack_upper, controller.state[6:12], rtol=0, atol=0)
