"""`--robot kinova` (issue 9): offered again, from a start pose chosen by measurement.

From the URDF's default pose (folded, σ_min(J) = 0.065 m/rad) FLTVE diverged within seconds in
every setting tried; from :data:`fltve_lab.model.robots.KINOVA_Q0` it tracks every path at the
paper's accuracy (ι = 0.01 s: ~4e-10 m) inside its band.
"""

import numpy as np
import pytest

from fltve_lab.lab.beyond import ERD_ROBOTS
from fltve_lab.model.robots import KINOVA_Q0, ROBOT_CHOICES, default_q0, load_robot
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate


@pytest.fixture(scope="module")
def kinova():
    return load_robot("kinova")


def test_kinova_starts_from_its_measured_pose_inside_the_urdf_limits(kinova):
    np.testing.assert_array_equal(kinova.q0, KINOVA_Q0)
    finite = np.isfinite(kinova.kinematics.lower_limits)
    assert np.all(kinova.q0[finite] > kinova.kinematics.lower_limits[finite])
    assert np.all(kinova.q0[finite] < kinova.kinematics.upper_limits[finite])
    sigma = np.linalg.svd(kinova.kinematics.jacobian(kinova.q0), compute_uv=False)
    assert sigma[-1] > 0.3  # well away from a singularity (the URDF default: 0.065)
    assert "kinova" in ROBOT_CHOICES and "kinova" in ERD_ROBOTS


@pytest.mark.parametrize(
    "path, width_deg",
    [("paper", 30.0), ("paper", 15.0), ("circle", 30.0), ("curve3d", 30.0)],
)
def test_fltve_tracks_every_path_on_kinova_inside_its_band(kinova, path, width_deg):
    result = simulate(RunConfig(robot="kinova", path=path, width_deg=width_deg, duration=80.0), robot=kinova)
    assert result.failure is None
    assert result.metrics.steady_error_max < 1e-8  # O(ι⁴)-level at ι = 0.01 s, like planar6 (~1e-9)
    assert result.metrics.max_limit_violation <= 1e-9  # never left q(t₀) ± width
    assert result.metrics.max_posture_drift < 1e-10  # layer 4 holds Σq


def test_the_urdf_default_pose_is_why_kinova_was_left_out(kinova):
    folded = tuple(default_q0(kinova.kinematics))
    result = simulate(RunConfig(robot="kinova", q0=folded, width_deg=30.0, duration=10.0), robot=kinova)
    assert result.failure is not None and result.failure.startswith("diverged at step 261")
