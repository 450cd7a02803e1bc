"""FLTVE (18) and conventional (19) controllers against independent computations and analysis."""

import numpy as np
import pytest

from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.formulas import PAPER
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.model.tasks import PostureTask

Q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
ARM = PlanarArm([1.0] * 6)


def paper_controller(**overrides) -> FltveController:
    settings = dict(dt=0.01, gain=0.1, limits=ConstantBand(Q0, np.pi / 12), task=PostureTask())
    settings.update(overrides)
    return FltveController(ARM, Q0, **settings)


def literal_w_and_nu(q, gamma, theta, target, target_rate, dt, h, lower, upper):
    """W and ν̃ exactly as printed in (9) and below (17): rows J; [I 2Λ]; [−I 2Γ]; A."""
    n = q.size
    jacobian = ARM.jacobian(q)
    w = np.block([
        [jacobian, np.zeros((2, 2 * n))],
        [np.eye(n), 2 * np.diag(gamma), np.zeros((n, n))],
        [-np.eye(n), np.zeros((n, n)), 2 * np.diag(theta)],
        [np.ones((1, n)), np.zeros((1, 2 * n))],
    ])
    nu = np.concatenate([
        dt * target_rate - h * (ARM.position(q) - target),
        -h * (q - upper + gamma**2),
        -h * (theta**2 - q + lower),
        [0.0],
    ])
    return w, nu


def test_first_step_from_rest_matches_equation_18():
    controller = paper_controller()
    target = ARM.position(Q0) + np.array([0.01, -0.02])
    controller.step(target)
    # From rest all past samples equal z₀ and Σ a_i = 1, so z₁ = z₀ + 111/50 W⁺ ν̃ (rate estimate 0).
    w, nu = literal_w_and_nu(Q0, np.ones(6), np.ones(6), target, np.zeros(2), 0.01, 0.1, Q0 - np.pi / 12, Q0 + np.pi / 12)
    z0 = np.concatenate([Q0, np.ones(6), np.ones(6)])
    np.testing.assert_allclose(controller.state, z0 + 111 / 50 * np.linalg.pinv(w) @ nu, rtol=0, atol=1e-14)


def test_later_steps_use_the_full_multistep_recurrence():
    controller = paper_controller(solver="pinv")
    path = PaperPath(ARM.position(Q0))
    states = [controller.state] * 4
    for k in range(6):
        controller.step(path.position(k * 0.01))
        states.insert(0, controller.state)
    # Check step 5 → 6 by hand: the rate is the paper's backward difference over four samples.
    z5, z4, z3, z2, z6 = states[1], states[2], states[3], states[4], states[0]
    targets = [path.position(k * 0.01) for k in (5, 4, 3, 2)]
    rate = (11 / 6 * targets[0] - 3 * targets[1] + 1.5 * targets[2] - targets[3] / 3) / 0.01
    w, nu = literal_w_and_nu(z5[:6], z5[6:12], z5[12:], targets[0], rate, 0.01, 0.1, Q0 - np.pi / 12, Q0 + np.pi / 12)
    expected = -7 / 100 * z5 + 33 / 50 * z4 + 67 / 100 * z3 - 13 / 50 * z2 + 111 / 50 * np.linalg.pinv(w) @ nu
    np.testing.assert_allclose(z6, expected, rtol=0, atol=1e-13)


def test_conventional_first_step_matches_equation_19():
    controller = ConventionalController(ARM, Q0, dt=0.01, gain=0.1)
    target = ARM.position(Q0) + np.array([0.02, 0.01])
    q1 = controller.step(target)
    expected = Q0 + 9 / 4 * np.linalg.pinv(ARM.jacobian(Q0)) @ (-0.1 * (ARM.position(Q0) - target))
    np.testing.assert_allclose(q1, expected, rtol=0, atol=1e-14)


def test_tracking_error_follows_the_linear_error_model():
    # A fixed target 1 mm away: each tracking row of W ż = ν holds exactly, so the error obeys
    # e_{k+1} = Σ a_i e_{k−i} − b h e_k up to second-order terms in the (tiny) joint steps.
    offset = np.array([1e-3, -5e-4])
    target = ARM.position(Q0) + offset
    controller = paper_controller()
    model = [-offset] * 4
    for _ in range(150):
        q = controller.step(target)
        model.insert(0, sum(a * e for a, e in zip(PAPER.a, model)) - PAPER.b * 0.1 * model[0])
        np.testing.assert_allclose(ARM.position(q) - target, model[0], atol=2e-7)
    assert np.linalg.norm(model[0]) < 1e-4 * np.linalg.norm(offset)


def test_posture_and_limits_hold_on_the_papers_path():
    controller = paper_controller()
    path = PaperPath(ARM.position(Q0))
    sums, margins = [], []
    for k in range(2000):
        q = controller.step(path.position(k * 0.01))
        sums.append(q.sum())
        margins.append(np.max(np.abs(q - Q0)) - np.pi / 12)
    np.testing.assert_allclose(sums, Q0.sum(), rtol=0, atol=1e-10)
    assert max(margins) < 0
    # ZND equilibrium of layers 2, 3: q⁺ − q = γ∘γ and q − q⁻ = θ∘θ once the transients died out.
    q, gamma, theta = controller.q, controller.slack_upper, controller.slack_lower
    np.testing.assert_allclose(Q0 + np.pi / 12 - q, gamma**2, atol=1e-6)
    np.testing.assert_allclose(q - (Q0 - np.pi / 12), theta**2, atol=1e-6)


def test_gain_and_task_can_change_between_steps():
    controller = paper_controller()
    controller.gain = 0.05
    np.testing.assert_allclose(controller.lam, 5.0)
    controller.task = None
    target = ARM.position(Q0) + np.array([0.01, 0.0])
    controller.step(target)
    # Without layer 4, W loses its last row; the step equals the literal solution without it.
    w, nu = literal_w_and_nu(Q0, np.ones(6), np.ones(6), target, np.zeros(2), 0.01, 0.05, Q0 - np.pi / 12, Q0 + np.pi / 12)
    z0 = np.concatenate([Q0, np.ones(6), np.ones(6)])
    np.testing.assert_allclose(controller.state, z0 + 2.22 * np.linalg.pinv(w[:-1]) @ nu[:-1], atol=1e-14)
    with pytest.raises(ConfigurationError, match="gain h must be a positive finite number"):
        controller.gain = -1.0


class _NanAfter:
    """Kinematics that turn to NaN after a number of calls (fault injection)."""

    def __init__(self, calls: int):
        self.calls = calls
        self.n_joints, self.task_dim, self.joint_names = ARM.n_joints, ARM.task_dim, ARM.joint_names

    def position_and_jacobian(self, q):
        self.calls -= 1
        position, jacobian = ARM.position_and_jacobian(q)
        return (position * np.nan, jacobian) if self.calls < 0 else (position, jacobian)

    def position(self, q):
        return ARM.position(q)


@pytest.mark.parametrize("cls", [FltveController, ConventionalController])
def test_divergence_keeps_the_last_good_state(cls):
    kinematics = _NanAfter(calls=3)
    extra = dict(limits=ConstantBand(Q0, np.pi / 12), task=PostureTask()) if cls is FltveController else {}
    controller = cls(kinematics, Q0, dt=0.01, gain=0.1, **extra)
    target = ARM.position(Q0)
    for _ in range(3):
        controller.step(target)
    good = controller.state
    with pytest.raises(DivergenceError, match=r"diverged at step 3 \(t = 0.03 s\): kinematics returned a non-finite f\(q\)"):
        controller.step(target)
    np.testing.assert_array_equal(controller.state, good)
    assert controller.step_index == 3
    controller.reset()
    np.testing.assert_array_equal(controller.q, Q0)


def test_unstable_gain_diverges_with_the_stable_range_in_the_message():
    controller = paper_controller(gain=0.3)
    path = PaperPath(ARM.position(Q0))
    with pytest.raises(DivergenceError, match=r"outside the stable range \(0, 0.2397\)"):
        for k in range(5000):
            controller.step(path.position(k * 0.01))


def test_startup_choice_does_not_change_the_steady_state():
    path = PaperPath(ARM.position(Q0))
    finals = {}
    for startup in ("rest", "euler"):
        controller = paper_controller(startup=startup)
        errors = []
        for k in range(3000):
            q = controller.step(path.position(k * 0.01))
            errors.append(np.linalg.norm(ARM.position(q) - path.position((k + 1) * 0.01)))
        finals[startup] = np.median(errors[1500:])
    np.testing.assert_allclose(finals["euler"], finals["rest"], rtol=0.05)


def test_bad_input_is_named():
    with pytest.raises(ConfigurationError, match="q0 must have 6 joint angles for this robot, got 5"):
        FltveController(ARM, Q0[:5], dt=0.01, gain=0.1, limits=ConstantBand(Q0[:5], 0.1))
    with pytest.raises(ConfigurationError, match=r"sampling gap ι \(dt\) must be a positive finite number"):
        ConventionalController(ARM, Q0, dt=0.0, gain=0.1)
    with pytest.raises(ConfigurationError, match="unknown solver 'qr'; choose one of: structured, pinv"):
        paper_controller(solver="qr")


def test_the_literal_solver_takes_every_step_from_the_first(monkeypatch):
    """solver="pinv": each increment is the literal pinv of W, the first step too.

    The first step sizes the state for the posture task's row; before the named state, that
    rebuild reset the literal flag, so step 0 alone went through the Schur complement.
    """
    from fltve_lab.control import step_engine

    calls = []
    literal_pinv = step_engine.min_norm_pinv
    monkeypatch.setattr(step_engine, "min_norm_pinv", lambda w, nu: calls.append(w.shape) or literal_pinv(w, nu))
    arm = PlanarArm([1.0] * 6)
    q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
    controller = FltveController(arm, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, np.pi / 12), task=PostureTask(), solver="pinv")
    path = PaperPath(arm.position(q0))
    for k in range(3):
        controller.step(path.position(0.01 * k))
    assert calls == [(3 + 12, 18)] * 3  # W is (m + j + 2n) × 3n at every step
