"""The continuous-time solution (10) as a reference, and the discrete algorithm (18) approaching it.

Analytic facts used here:

* Where W(z) has full row rank, ż = W⁺ν solves W ż = ν exactly, so every ZND residual obeys
  ė = −λe: the tracking error f(q) − l_d, the slack residuals q − q⁺ + γ∘γ and θ∘θ − q + q⁻
  decay as e(t₀) exp(−λt), and layer 4 (A q̇ = 0 with A = 1ᵀ) keeps Σq constant.
* Formula (11) has local truncation error O(ι⁴), so with start values accurate to O(ι⁴) the
  discrete solution is O(ι³) from the continuous one at a fixed time and fixed λ (Dahlquist):
  halving ι divides the difference by 2³ = 8. The "rest" start-up's repeated z(t₀) is only O(ι)
  accurate when ż(t₀) ≠ 0, which alone makes the joints converge at first order (issue 14).
"""

from __future__ import annotations

import numpy as np
import pytest

from fltve_lab.control.controllers import FltveController
from fltve_lab.errors import ConfigurationError
from fltve_lab.model.paths import PaperPath, make_path
from fltve_lab.model.literal import LiteralStep
from fltve_lab.run.reference import ContinuousSystem, continuous_history, continuous_reference, path_rate
from fltve_lab.run.config import RunConfig, build_controller
from fltve_lab.run.simulate import simulate

WIDTH = np.deg2rad(15.0)


@pytest.fixture(scope="module")
def robot(planar6):
    return planar6


class RestingPath:
    """A path whose first three derivatives vanish at t₀ = 0 (so ż(t₀) = z̈(t₀) = 0).

    l_d(t) = c + 0.3 s(t) [1, 0.5] + 0.2 sin³(πt/8) [0, 1] with s(t) = (1 − cos(πt/4))²/4 ~ t⁴.
    """

    dim = 2

    def __init__(self, offset: np.ndarray):
        self.offset = np.asarray(offset, dtype=float)

    def position(self, t: float) -> np.ndarray:
        s = (1 - np.cos(np.pi * t / 4)) ** 2 / 4
        return self.offset + 0.3 * s * np.array([1.0, 0.5]) + 0.2 * np.sin(np.pi * t / 8) ** 3 * np.array([0.0, 1.0])


def test_path_rate_matches_the_analytic_derivative_of_the_paper_path():
    path = PaperPath(np.array([2.0, 3.0]))
    a, b = np.pi / 8, np.pi / 12
    for t in np.random.default_rng(3).uniform(0, 80, 20):
        expected = np.array(
            [
                0.6 * (a * np.cos(a * t) * np.cos(b * t) - b * np.sin(a * t) * np.sin(b * t)),
                0.4 * (a * np.cos(a * t) * np.sin(b * t) + b * np.sin(a * t) * np.cos(b * t)),
            ]
        )
        np.testing.assert_allclose(path_rate(path, t), expected, rtol=0, atol=1e-11)


def test_reference_layers_decay_exactly_like_exp_minus_lambda_t(robot):
    """Offset start: each ZND residual equals its initial value times exp(−λt)."""
    lam = 5.0
    q0 = robot.q0
    offset = np.array([0.05, -0.03])
    path = make_path("paper", robot.kinematics.position(q0) + offset)
    times = np.linspace(0.0, 2.0, 41)
    z = continuous_reference(RunConfig(), times, lam=lam, robot=robot, path=path)
    q, gamma, theta = z[:, :6], z[:, 6:12], z[:, 12:]
    decay = np.exp(-lam * times)[:, None]

    tracking = np.array([robot.kinematics.position(qk) - path.position(t) for qk, t in zip(q, times)])
    # The path starts at c = f(q(t₀)) + δ, so f(q) − l_d starts at −δ.
    np.testing.assert_allclose(tracking, -offset * decay, rtol=0, atol=1e-10)
    # γ(t₀) = θ(t₀) = 1 and the band q(t₀) ± w: both slack residuals start at 1 − w.
    np.testing.assert_allclose(q - (q0 + WIDTH) + gamma**2, (1 - WIDTH) * decay * np.ones(6), rtol=0, atol=1e-10)
    np.testing.assert_allclose(theta**2 - q + (q0 - WIDTH), (1 - WIDTH) * decay * np.ones(6), rtol=0, atol=1e-10)
    np.testing.assert_allclose(q.sum(axis=1), q0.sum(), rtol=0, atol=1e-9)


def test_reference_keeps_the_joint_sum_and_the_band_on_the_paper_experiment(robot):
    times = np.linspace(0.0, 14.0, 281)
    z = continuous_reference(RunConfig(duration=14.0), times, lam=10.0, robot=robot)
    q = z[:, :6]
    np.testing.assert_allclose(q.sum(axis=1), robot.q0.sum(), rtol=0, atol=1e-9)
    # Joint 1 comes within ~1e-5 rad of its lower bound near t = 12.3 s, but stays inside.
    assert np.max(np.maximum(q - (robot.q0 + WIDTH), (robot.q0 - WIDTH) - q)) < 0


def _fltve_at(robot, dt: float, lam: float, duration: float, path, slack0) -> np.ndarray:
    """Step (18) directly (the band and posture task of the paper), return z(duration)."""
    configured = build_controller(RunConfig(dt=dt, gain=lam * dt), robot, robot.q0)
    controller = FltveController(
        robot.kinematics, robot.q0, dt=dt, gain=lam * dt, limits=configured.limits, task=configured.task, slack0=slack0
    )
    for k in range(int(round(duration / dt))):
        controller.step(path.position(k * dt))
    return controller.state


def test_discrete_algorithm_converges_to_the_reference_at_third_order(robot):
    """Consistent start (path at rest at t₀, slacks γ², θ² equal to the margins): O(ι³).

    With ż(t₀) = z̈(t₀) = 0 the rest start-up (z(t₋ᵢ) = z(t₀)) and the online derivative's
    start-up (l̇_d = 0, then lower-order differences) are accurate enough not to spoil the formula's
    order, so halving ι at λ = 10/s divides ‖q_ι(2 s) − q(2 s)‖ by 2³ = 8. Measured: 8.00, 8.00.
    The margin [6, 10] rejects both second order (4) and anything suspiciously better.
    """
    lam, duration = 10.0, 2.0
    slack0 = np.sqrt(WIDTH)
    path = RestingPath(robot.kinematics.position(robot.q0))
    reference = continuous_reference(RunConfig(), np.array([duration]), lam=lam, robot=robot, slack0=slack0, path=path)[-1]
    gaps = (0.01, 0.005, 0.0025)
    differences = [np.linalg.norm(_fltve_at(robot, dt, lam, duration, path, slack0)[:6] - reference[:6]) for dt in gaps]
    ratios = np.array(differences[:-1]) / np.array(differences[1:])
    assert differences[-1] < 1e-9
    assert np.all((ratios > 6) & (ratios < 10)), ratios


def test_paper_startup_leaves_a_first_order_offset_in_the_self_motion(robot):
    """The "rest" start is not consistent: it repeats z(t₀) as z(t₋₁…t₋₃) although ż(t₀) ≠ 0.

    The multistep formula then reads a history that is O(ι) off the solution (and l̇_d(t₀) ≈
    0.24 m/s is estimated as 0, then by lower-order differences, but that is not what matters:
    see the next test). The tracking part of the error decays like exp(−λt); the part along the
    self-motion (null space of C = [J; 1ᵀ], which no layer corrects) stays. So at fixed λ the
    joints converge to the reference only at first order (ratio 2 per halving; measured 2.07,
    2.01), the offset lies almost entirely in null(C) (‖C Δq‖ ≈ 1e-4 ‖Δq‖ at ι ≤ 0.005 s) and the
    joint sum is untouched.
    """
    lam, duration = 10.0, 2.0
    config = RunConfig(duration=duration)
    q_ref = continuous_reference(config, np.array([duration]), lam=lam, robot=robot)[-1, :6]
    constraint_rows = np.vstack([robot.kinematics.jacobian(q_ref), np.ones((1, 6))])
    offsets = [simulate(config.with_(dt=dt, gain=lam * dt), robot=robot).q[-1] - q_ref for dt in (0.01, 0.005, 0.0025)]
    sizes = np.array([np.linalg.norm(d) for d in offsets])
    ratios = sizes[:-1] / sizes[1:]
    assert np.all((ratios > 1.7) & (ratios < 2.4)), ratios
    for offset in offsets[1:]:
        assert np.linalg.norm(constraint_rows @ offset) < 1e-2 * np.linalg.norm(offset)
        np.testing.assert_allclose(offset.sum(), 0.0, atol=1e-12)


def _offsets_from(robot, mode: str, lam: float = 10.0, duration: float = 2.0) -> np.ndarray:
    """‖q_ι(2 s) − q(2 s)‖ for ι = 0.01, 0.005, 0.0025 s with a start-up history of ``mode``."""
    config = RunConfig(duration=duration)
    q_ref = continuous_reference(config, np.array([duration]), lam=lam, robot=robot)[-1, :6]
    sizes = []
    for dt in (0.01, 0.005, 0.0025):
        run_config = config.with_(dt=dt, gain=lam * dt)
        states, targets = continuous_history(run_config, robot=robot)
        history = {"exact l̇_d": (None, targets), "history of (10)": (states, targets)}[mode]
        sizes.append(np.linalg.norm(simulate(run_config, robot=robot, history=history).q[-1] - q_ref))
    return np.array(sizes)


def test_the_repeated_history_alone_causes_the_first_order_offset(robot):
    """With l̇_d exact from the first step (path samples before t₀) but z(t₀) repeated: still first
    order (measured 2.00, 2.00 per halving), so the unknown l̇_d(t₀) is not the cause."""
    sizes = _offsets_from(robot, "exact l̇_d")
    np.testing.assert_allclose(sizes[:-1] / sizes[1:], 2.0, rtol=0.05)


def test_a_start_consistent_with_10_restores_third_order(robot):
    """History z(t₋₁…t₋₃) and l_d(t₋₁…t₋₃) from (10) integrated backward: O(ι³) (measured 8.4, 8.2)."""
    sizes = _offsets_from(robot, "history of (10)")
    ratios = sizes[:-1] / sizes[1:]
    assert np.all((ratios > 6) & (ratios < 10)), ratios
    assert sizes[-1] < 1e-10


@pytest.mark.parametrize("slack0, rest_violation", [(1.0, 7.0e-4), (float(np.sqrt(WIDTH)), 1.5e-5)])
def test_the_overshoot_at_coarse_dt_comes_from_the_start_up(robot, slack0, rest_violation):
    """ι = 0.1 s, the paper's run: "rest" leaves the band (+7.0e-4 rad; +1.5e-5 with slacks consistent
    with the band), while the Euler start and the history of (10) keep it (−3e-6 … −1.1e-5 rad)."""
    config = RunConfig(dt=0.1, slack0=slack0)
    rest = simulate(config, robot=robot).metrics.max_limit_violation
    euler = simulate(config.with_(startup="euler"), robot=robot).metrics.max_limit_violation
    history = simulate(config, robot=robot, history=continuous_history(config, robot=robot)).metrics.max_limit_violation
    np.testing.assert_allclose(rest, rest_violation, rtol=0.05)
    assert -1.2e-5 < euler < -3e-6 and -1.2e-5 < history < -3e-6, (euler, history)


def test_prime_rejects_a_history_it_cannot_use(robot):
    config = RunConfig()
    controller = build_controller(config, robot, robot.q0)
    with pytest.raises(ConfigurationError, match="past states must be 3 finite rows of 18"):
        controller.prime(np.zeros((2, 18)))
    with pytest.raises(ConfigurationError, match="past targets must be 1 to 3 rows of 2"):
        controller.prime(None, np.zeros((4, 2)))
    controller.step(robot.kinematics.position(robot.q0))
    with pytest.raises(ConfigurationError, match="only be given at t₀"):
        controller.prime(np.zeros((3, 18)))
    with pytest.raises(ConfigurationError, match="cannot be combined with 'euler'"):
        build_controller(config.with_(startup="euler"), robot, robot.q0).prime(np.zeros((3, 18)))


def test_a_primed_run_is_the_printed_step_from_that_history(robot):
    config = RunConfig(dt=0.1, duration=20.0)
    states, targets = continuous_history(config, robot=robot)
    controller = build_controller(config, robot, robot.q0)
    controller.prime(states, targets)
    literal = LiteralStep(controller)
    literal.history[1:] = list(states)
    for row in targets[::-1]:  # oldest first: the estimator keeps the newest three, newest first
        literal.derivative.push(row)
    path = make_path("paper", robot.kinematics.position(robot.q0))
    compiled = np.array([controller.step(path.position(k * 0.1)) for k in range(200)])
    printed = np.array([literal.step(path.position(k * 0.1))[:6] for k in range(200)])
    np.testing.assert_allclose(compiled, printed, rtol=0, atol=1e-10)
    np.testing.assert_allclose(compiled[-1], simulate(config, robot=robot, history=(states, targets)).q[-1], rtol=0, atol=0)


def test_reference_rejects_what_it_cannot_represent(robot):
    with pytest.raises(ConfigurationError, match="continuous reference is the FLTVE solution"):
        ContinuousSystem(RunConfig(algorithm="conventional"), robot=robot)
    with pytest.raises(ConfigurationError, match="noise-free"):
        ContinuousSystem(RunConfig(joint_noise_std=1e-3), robot=robot)
    with pytest.raises(ConfigurationError, match="λ must be a positive number"):
        ContinuousSystem(RunConfig(), lam=-1.0, robot=robot)
    with pytest.raises(ConfigurationError, match="increasing"):
        continuous_reference(RunConfig(), np.array([1.0, 0.5]), robot=robot)
