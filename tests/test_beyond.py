"""Beyond the paper: task presets, time-varying bands, disturbances, spatial arms, formula choice."""

import numpy as np
import pytest

from fltve_lab.control.controllers import FltveController
from fltve_lab.errors import ConfigurationError
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import ConstantBand, OscillatingBand, ShrinkingBand
from fltve_lab.model.paths import PaperPath, SpatialCurvePath, spatial_plane
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.model.tasks import CustomTask, make_task


def test_a_locked_joint_keeps_its_value():
    result = simulate(RunConfig(task="lock:3", width_deg=30, duration=20))
    np.testing.assert_allclose(result.q[:, 2], result.q[0, 2], rtol=0, atol=1e-9)
    assert result.metrics.steady_error_median < 1e-8


def test_coupled_joints_move_together():
    result = simulate(RunConfig(task="couple:1,2", width_deg=30, duration=20))
    np.testing.assert_allclose(result.q[:, 0] - result.q[:, 1], result.q[0, 0] - result.q[0, 1], atol=1e-9)
    assert np.ptp(result.q[:, 0]) > 0.1  # they do move


def test_custom_task_from_python_follows_a_drifting_d():
    # A q̇ = d with A = [1, 0, 2, 0, 0, 0], d = 0.01 rad/s: q₁ + 2 q₃ grows by exactly 0.01 t
    # once the multistep history is linear in t (the joint rows are an exact linear recurrence).
    arm = PlanarArm([1.0] * 6)
    q0 = np.array([3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
    task = CustomTask(A=[[1, 0, 2, 0, 0, 0]], d=lambda t: [0.01])
    controller = FltveController(arm, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, np.pi / 6), task=task)
    path = PaperPath(arm.position(q0))
    combos = []
    for k in range(1000):
        q = controller.step(path.position(k * 0.01))
        combos.append(q[0] + 2 * q[2])
    slope = np.diff(combos[500:]) / 0.01
    np.testing.assert_allclose(slope, 0.01, atol=1e-9)
    with pytest.raises(ConfigurationError, match=r"custom task shapes must be A \(1, 6\)"):
        CustomTask(A=[[1, 0, 2]]).matrices(0.0, 6)


@pytest.mark.parametrize("spec, message", [("lock:0", r"task 'lock:0': joints are numbered from 1; use lock:K with K >= 1"),
                                            ("couple:2,2", r"task 'couple:2,2': couple:I,J holds q_I - q_J, which is 0 "
                                                           r"when I = J = 2; choose two different joints, e.g. couple:2,3"),
                                            ("couple:1", "unknown task 'couple:1'"),
                                            ("spin", "choose one of: posture, lock:K, couple:I,J, none")])
def test_bad_task_specs(spec, message):
    with pytest.raises(ConfigurationError, match=message):
        make_task(spec)


def test_shrinking_band_is_respected_and_its_rate_enters_nu():
    band = ShrinkingBand(np.zeros(2), 0.4, 0.2, time_constant=5.0)
    # Rates are the analytic derivative of the bounds (central difference check).
    t, step = 3.0, 1e-6
    lower_rate, upper_rate = band.rates(t)
    numeric = (np.array(band.bounds(t + step)) - np.array(band.bounds(t - step))) / (2 * step)
    np.testing.assert_allclose([lower_rate, upper_rate], numeric, rtol=1e-7)
    result = simulate(RunConfig(limits="shrinking", width_deg=30, duration=48))
    assert result.metrics.max_limit_violation < 0
    np.testing.assert_allclose(result.upper[-1] - result.lower[-1], 2 * np.deg2rad(15 + 15 * np.exp(-4.8)), rtol=1e-12)
    assert result.metrics.steady_error_median < 1e-8


def test_oscillating_band_moves_and_is_respected():
    band = OscillatingBand(np.zeros(3), 0.3, 0.1, period=8.0)
    np.testing.assert_allclose(band.bounds(2.0)[1], 0.4)
    np.testing.assert_allclose(band.rates(0.0)[0], 0.1 * 2 * np.pi / 8.0)
    result = simulate(RunConfig(limits="oscillating", width_deg=30, duration=48))
    assert result.metrics.max_limit_violation < 0
    assert np.ptp(result.upper[:, 0]) > 0.3  # the band really swings (±w/3 = ±10°)
    with pytest.raises(ConfigurationError, match="amplitude < half-width"):
        OscillatingBand(np.zeros(2), 0.1, 0.2)


def test_joint_noise_raises_the_error_in_proportion():
    errors = [simulate(RunConfig(joint_noise_std=s, duration=20)).metrics.steady_error_median for s in (1e-6, 4e-6)]
    np.testing.assert_allclose(errors[1] / errors[0], 4.0, rtol=0.15)
    assert errors[0] > 100 * 2.2e-9  # far above the noise-free 2e-9


def test_constant_disturbance_on_nu_gives_the_analytic_offset():
    # ė = −λ e + c (tracking rows, per axis) settles at e = c/λ: ‖e‖ = √2 c/λ for two axes.
    c, lam = 1e-4, 10.0
    result = simulate(RunConfig(nu_constant=c, task="none", width_deg=60, duration=20))
    np.testing.assert_allclose(result.metrics.steady_error_median, np.sqrt(2) * c / lam, rtol=0.05)


def test_noise_is_seeded():
    first = simulate(RunConfig(nu_noise_std=1e-3, duration=2, seed=7)).q
    again = simulate(RunConfig(nu_noise_std=1e-3, duration=2, seed=7)).q
    other = simulate(RunConfig(nu_noise_std=1e-3, duration=2, seed=8)).q
    np.testing.assert_array_equal(first, again)
    assert np.max(np.abs(first - other)) > 1e-6


def test_seven_dof_arm_tracks_the_papers_path_in_3d():
    planar = simulate(RunConfig(duration=24)).metrics.steady_error_median
    spatial = simulate(RunConfig(robot="arm7", posture=False, width_deg=30, duration=24))
    assert spatial.desired.shape[1] == 3
    assert spatial.metrics.max_limit_violation < 0
    # Same order of magnitude as the planar arm at the same ι.
    assert planar / 10 < spatial.metrics.steady_error_median < planar * 10


def test_spatial_paths_lie_in_the_plane_facing_the_base():
    start = np.array([0.5, 0.5, 0.8])
    basis = spatial_plane(start)
    np.testing.assert_allclose(basis @ basis.T, np.eye(2), atol=1e-15)
    np.testing.assert_allclose(basis[0] @ [1, 1, 0], 0, atol=1e-15)  # sideways, not towards the base
    path = PaperPath(start, basis=basis)
    for t in (3.0, 11.0):
        np.testing.assert_allclose((path.position(t) - start) @ np.cross(*basis), 0, atol=1e-15)
    curve = SpatialCurvePath(start, basis=basis)
    np.testing.assert_allclose(curve.position(0.0), start)
    assert abs((curve.position(8.0) - start) @ np.cross(*basis)) > 0.4  # leaves the plane: 3-D
    result = simulate(RunConfig(robot="arm7", path="curve3d", posture=False, width_deg=30, duration=16))
    assert result.metrics.steady_error_median < 1e-8


@pytest.mark.parametrize("formula, order", [("paper", 3), ("euler", 1)])
def test_formula_choice_sets_the_error_order(formula, order):
    # Steady error falls as ι^{order+1} at fixed h: compare ι = 0.02 and 0.01 on the paper's run.
    errors = [simulate(RunConfig(formula=formula, dt=dt, duration=24)).metrics.steady_error_median for dt in (0.02, 0.01)]
    np.testing.assert_allclose(np.log2(errors[0] / errors[1]), order + 1, atol=0.4)
