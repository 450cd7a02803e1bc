"""QP-based differential IK (fltve_lab.control.qp_ik): against independent computations.

The damped least-squares identity used below. With no inequality active (a wide band) and no
layer-4 task, pink's QP is unconstrained:

    minimise  ½ ‖W (J Δq + α e)‖² + ½ μ ‖Δq‖²,   W = c I (c = tracking cost),

with e = f(q) − p*, α = h and p* = l_d + (ι/h) l̇_d, so −α e = ι l̇_d − h (f − l_d) =: r. Its
gradient c² Jᵀ(J Δq − r) + μ Δq vanishes at

    Δq = (c² JᵀJ + μ I)⁻¹ c² Jᵀ r,

the damped least-squares (Levenberg-Marquardt) step, and q_{k+1} = q_k + Δq. Here J and f come
from the closed-form planar kinematics (not pinocchio) and l̇_d from the backward-difference
weights written out again, so nothing of the controller is reused.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import qpsolvers

from fltve_lab.errors import ConfigurationError, DivergenceError, QpFailure
from fltve_lab.model.kinematics import PlanarArm, UrdfKinematics, planar_urdf
from fltve_lab.model.limits import ConstantBand, OscillatingBand, ShrinkingBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.control.qp_ik import BACKEND_TOLERANCES, DEFAULT_DAMPING, QP_BACKENDS, QpIkController
from fltve_lab.model.robots import PAPER_Q0
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.model.tasks import LockJointTask, PostureTask

ARM = PlanarArm([1.0] * 6)
BAND = np.deg2rad(15.0)


def paper_path() -> PaperPath:
    return PaperPath(ARM.position(PAPER_Q0))


def controller(**overrides) -> QpIkController:
    settings = dict(dt=0.01, gain=0.1, limits=ConstantBand(PAPER_Q0, BAND), task=PostureTask())
    settings.update(overrides)
    return QpIkController(ARM, PAPER_Q0, **settings)


def backward_difference(samples: list[np.ndarray], dt: float) -> np.ndarray:
    """l̇_d(t_k) from l_d(t_k), l_d(t_{k−1}), ... (newest first), the paper's weights and start-up."""
    weights = {1: [0.0], 2: [1.0, -1.0], 3: [1.5, -2.0, 0.5], 4: [11 / 6, -3.0, 1.5, -1 / 3]}[min(len(samples), 4)]
    return sum(w * s for w, s in zip(weights, samples)) / dt


@pytest.mark.parametrize("task", [PostureTask(), None], ids=["posture", "no-task"])
def test_two_backends_agree_on_the_same_step(task):
    qp = controller(task=task, limits=ShrinkingBand(PAPER_Q0, BAND, BAND / 2, 5.0))
    path = paper_path()
    compared = 0
    for k in range(1500):
        target = path.position(k * qp.dt)
        if k % 50 == 7:
            problem = qp.next_problem(target)
            daqp = qpsolvers.solve_problem(problem, "daqp", **BACKEND_TOLERANCES["daqp"])
            proxqp = qpsolvers.solve_problem(problem, "proxqp", **BACKEND_TOLERANCES["proxqp"])
            assert daqp.found and proxqp.found
            np.testing.assert_allclose(proxqp.x, daqp.x, rtol=0, atol=1e-8)
            compared += 1
        qp.step(target)
    assert compared == 30


def test_two_backend_controllers_take_the_same_step():
    path = paper_path()
    first, second = controller(qp_backend="daqp"), controller(qp_backend="proxqp")
    for k in range(200):
        target = path.position(k * 0.01)
        q_daqp, q_proxqp = first.step(target), second.step(target)
        np.testing.assert_allclose(q_proxqp, q_daqp, rtol=0, atol=1e-8)
        second.engine.hist[0] = first.state  # compare step by step, not accumulated drift


@pytest.mark.parametrize(
    "band",
    [
        ConstantBand(PAPER_Q0, BAND),
        ShrinkingBand(PAPER_Q0, BAND, BAND / 2, 5.0),
        OscillatingBand(PAPER_Q0, BAND, BAND / 3, 8.0),
    ],
    ids=["constant", "shrinking", "oscillating"],
)
@pytest.mark.parametrize("backend", QP_BACKENDS)
def test_every_step_satisfies_its_bounds(band, backend):
    qp = controller(limits=band, qp_backend=backend)
    path = paper_path()
    tolerance = 1e-10
    for k in range(1500):
        t = k * qp.dt
        target = path.position(t)
        problem = qp.next_problem(target)
        q = qp.q
        q_next = qp.step(target)
        step = q_next - q
        # the QP's own constraints G Δq ≤ h and A Δq = b ...
        assert np.max(problem.G @ step - problem.h) <= tolerance
        np.testing.assert_allclose(problem.A @ step, problem.b, rtol=0, atol=tolerance)
        # ... which are, computed again from the band: q⁻(t) + ι q̇⁻(t) ≤ q_{k+1} ≤ q⁺(t) + ι q̇⁺(t)
        lower, upper = band.bounds(t)
        lower_rate, upper_rate = band.rates(t)
        assert np.all(q_next <= upper + qp.dt * upper_rate + tolerance)
        assert np.all(q_next >= lower + qp.dt * lower_rate - tolerance)
        # and the posture row: Σq stays Σq(t₀)
        assert abs(q_next.sum() - PAPER_Q0.sum()) <= 1e-10


@pytest.mark.parametrize("cost", [1.0, 3.0])
def test_wide_band_without_task_is_the_damped_least_squares_step(cost):
    dt, h = 0.01, 0.1
    qp = controller(task=None, limits=ConstantBand(PAPER_Q0, np.pi), tracking_cost=cost, dt=dt, gain=h)
    path = paper_path()
    samples: list[np.ndarray] = []
    for k in range(400):
        target = path.position(k * dt)
        samples.insert(0, target)
        q = qp.q
        position, jacobian = ARM.position(q), ARM.jacobian(q)
        r = dt * backward_difference(samples, dt) - h * (position - target)
        expected = np.linalg.solve(cost**2 * jacobian.T @ jacobian + DEFAULT_DAMPING * np.eye(6), cost**2 * jacobian.T @ r)
        step = qp.step(target) - q
        np.testing.assert_allclose(step, expected, rtol=0, atol=1e-11)


def test_infeasible_qp_is_a_divergence_error_with_evidence():
    class JumpingBand:
        """A band that moves 0.2 rad away from the locked joint at t = 0.05 s."""

        def bounds(self, t):
            shift = 0.0 if t < 0.05 - 1e-9 else 0.3
            return PAPER_Q0 - 0.1 + shift, PAPER_Q0 + 0.1 + shift

        def rates(self, t):
            return np.zeros(6), np.zeros(6)

    qp = controller(limits=JumpingBand(), task=LockJointTask(0))
    hold = ARM.position(PAPER_Q0)
    for _ in range(5):
        qp.step(hold)
    q_before = qp.q
    with pytest.raises(QpFailure) as raised:
        qp.step(hold)
    error = raised.value
    assert isinstance(error, DivergenceError)
    assert (error.step, error.time) == (5, pytest.approx(0.05))
    assert str(error).startswith(
        "diverged at step 5 (t = 0.05 s): QP IK (daqp) found no solution; the layer-4 equality (1 row) and "
        "the band cannot both hold; joints outside the next band: 1 (-0.2 rad), 2 (-0.2 rad)"
    )
    assert error.solution.found is False
    np.testing.assert_allclose(error.problem.A, [[1, 0, 0, 0, 0, 0]])
    # nothing is lost: the controller keeps its last good state
    np.testing.assert_array_equal(qp.q, q_before)
    assert qp.step_index == 5


def test_singular_qp_is_a_divergence_error():
    arm = PlanarArm([1.0] * 3)
    q0 = np.full(3, 0.3)
    qp = QpIkController(arm, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, np.pi), damping=0.0)
    with pytest.raises(QpFailure, match=r"singular QP: the step is not unique .* over 3 joints, damping μ = 0\); use a damping μ > 0"):
        qp.step(arm.position(q0) + 0.01)
    np.testing.assert_array_equal(qp.q, q0)


def test_bad_settings_are_refused():
    with pytest.raises(ConfigurationError, match="unknown QP backend 'osqp'; choose one of: daqp, proxqp"):
        controller(qp_backend="osqp")
    with pytest.raises(ConfigurationError, match="unknown QP backend 'osqp'; choose one of: daqp, proxqp"):
        RunConfig(algorithm="qp", qp_backend="osqp")
    with pytest.raises(ConfigurationError, match="unknown task mode 'soft'; choose one of: constraint, cost"):
        controller(task_as="soft")
    with pytest.raises(ConfigurationError, match=r"QP damping μ must be a finite number >= 0, got -1.0"):
        controller(damping=-1)
    with pytest.raises(ConfigurationError, match="--formula paper does not apply to qp"):
        RunConfig(algorithm="qp", formula="paper")
    with pytest.raises(ConfigurationError, match="unequal links"):
        QpIkController(PlanarArm([1.0, 2.0]), np.zeros(2), dt=0.01, gain=0.1, limits=ConstantBand(np.zeros(2), 1.0))


def test_steady_error_shrinks_like_dt_squared_and_band_and_posture_hold():
    """Euler-type step: e ≈ C ι² at fixed h; measured on 20 s of the paper's experiment."""
    errors = {}
    for dt in (0.02, 0.01):
        result = simulate(RunConfig(algorithm="qp", dt=dt, duration=20.0))
        assert result.failure is None
        errors[dt] = result.metrics.steady_error_median
        assert result.metrics.max_limit_violation <= 1e-12
        assert result.metrics.max_posture_drift <= 1e-12
    slope = np.log(errors[0.02] / errors[0.01]) / np.log(2.0)
    assert 1.8 < slope < 2.2, slope


def test_posture_as_a_cost_drifts_less_than_without_it():
    path = paper_path()
    drifts = {}
    for name, settings in {"constraint": {}, "cost": {"task_as": "cost"}, "none": {"task": None}}.items():
        qp = controller(**settings)
        worst = 0.0
        for k in range(1000):
            worst = max(worst, abs(qp.step(path.position(k * 0.01)).sum() - PAPER_Q0.sum()))
        drifts[name] = worst
    assert drifts["constraint"] <= 1e-12
    assert drifts["none"] > 1e-2  # the minimum-norm self-motion turns the last link
    assert drifts["cost"] < 1e-6 * drifts["none"]


def test_spatial_arm_tracks_and_holds_its_band():
    result = simulate(RunConfig(algorithm="qp", robot="arm7", duration=10.0, width_deg=30.0))
    assert result.failure is None
    assert result.metrics.steady_error_median < 1e-4
    assert result.metrics.max_limit_violation <= 1e-12


def test_planar_inert_axis_changes_nothing():
    """Tracking the planar arm on "xyz": its z row of J is identically 0, so the step is the xy one."""
    xyz = UrdfKinematics(planar_urdf(6), "ee", "xyz")
    planar = controller()
    spatial = QpIkController(xyz, PAPER_Q0, dt=0.01, gain=0.1, limits=ConstantBand(PAPER_Q0, BAND), task=PostureTask())
    path = paper_path()
    for k in range(300):
        target = path.position(k * 0.01)
        np.testing.assert_allclose(spatial.step(np.append(target, 0.0)), planar.step(target), rtol=0, atol=1e-12)
    np.testing.assert_allclose(xyz.position(spatial.q)[2], 0.0, atol=1e-15)


def test_run_json_has_the_same_keys_for_every_algorithm():
    keys = {}
    for algorithm in ("fltve", "conventional", "qp"):
        done = subprocess.run(
            [sys.executable, "-m", "fltve_lab.cli", "run", "--algorithm", algorithm, "--duration", "1", "--json"],
            capture_output=True, text=True, timeout=300,
        )
        assert done.returncode == 0, done.stderr
        summary = json.loads(done.stdout)
        keys[algorithm] = (sorted(summary), sorted(summary["settings"]))
        assert summary["settings"]["algorithm"] == algorithm
        assert summary["failure"] is None
    assert keys["qp"] == keys["fltve"] == keys["conventional"]


def test_live_task_change_holds_from_that_step_and_reset_restores_q0():
    path = paper_path()
    qp = controller(task=None)
    for k in range(100):
        qp.step(path.position(k * 0.01))
    qp.task = LockJointTask(2)
    held = qp.q[2]
    assert abs(held - PAPER_Q0[2]) > 1e-3  # the joint had moved: the lock holds it where it is now
    for k in range(100, 300):
        np.testing.assert_allclose(qp.step(path.position(k * 0.01))[2], held, rtol=0, atol=1e-12)
    qp.reset()
    for k in range(50):
        np.testing.assert_allclose(qp.step(path.position(k * 0.01))[2], PAPER_Q0[2], rtol=0, atol=1e-12)
