"""The end-effector region reachable inside a joint band (issue 15, the drag target's region),
against the analytic workspace of a two-link planar arm."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError
from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.model.limits import band_workspace

L1, L2 = 1.0, 0.6
LOWER, UPPER = np.array([0.3, 0.2]), np.array([0.9, 1.0])


def _radius(q2):
    """|f| of the two-link arm: |l₁ + l₂ e^{i q₂}|, decreasing in q₂ on [0, π]."""
    return np.abs(L1 + L2 * np.exp(1j * np.asarray(q2)))


def test_a_two_link_band_reaches_the_analytic_annular_sector():
    arm = PlanarArm([L1, L2])
    region = band_workspace(arm, LOWER, UPPER, samples=3000, seed=1)
    r = np.hypot(*region.points.T)
    # |f| depends on q₂ only: r ∈ [r(q₂⁺), r(q₂⁻)], both attained with q₂ on its bound
    np.testing.assert_allclose([r.min(), r.max()], [_radius(UPPER[1]), _radius(LOWER[1])], rtol=1e-12)
    # the tip's angle is q₁ + atan2(l₂ sin q₂, l₁ + l₂ cos q₂): within the band's image
    angle = np.arctan2(region.points[:, 1], region.points[:, 0])
    offset = np.arctan2(L2 * np.sin(region.joints[:, 1]), L1 + L2 * np.cos(region.joints[:, 1]))
    np.testing.assert_allclose(angle, region.joints[:, 0] + offset, atol=1e-12)
    assert np.all((region.joints >= LOWER) & (region.joints <= UPPER))
    # inside: the sector's middle; outside: the unconstrained reach l₁ + l₂ (q₂ = 0 is out of band)
    middle = 0.5 * (_radius(UPPER[1]) + _radius(LOWER[1])) * np.array([math.cos(1.0), math.sin(1.0)])
    assert region.reachable(middle)
    far = _radius(0.6) * np.array([math.cos(-0.2), math.sin(-0.2)])  # below the sector's lower edge
    assert not region.reachable(far)
    # independently: the distance to the band's image on a fine grid, f = l₁ e^{i q₁} + l₂ e^{i (q₁ + q₂)}
    q1, q2 = np.meshgrid(np.linspace(LOWER[0], UPPER[0], 600), np.linspace(LOWER[1], UPPER[1], 600))
    grid = L1 * np.exp(1j * q1) + L2 * np.exp(1j * (q1 + q2))
    np.testing.assert_allclose(region.distance(far), np.abs(grid - complex(*far)).min(), rtol=0.01)
    assert region.distance(far) > 0.3
    assert region.spacing < 0.05


def test_with_the_posture_task_the_last_link_keeps_its_angle():
    """A = [1 1] holds q₁ + q₂: the tip is l₁ e^{i q₁} + l₂ e^{i c}, an arc of radius l₁ about l₂ e^{i c}."""
    arm = PlanarArm([L1, L2])
    anchor = np.array([0.6, 0.6])
    region = band_workspace(arm, LOWER, UPPER, task_rows=np.ones((1, 2)), anchor=anchor, samples=2000, seed=2)
    np.testing.assert_allclose(region.joints.sum(axis=1), anchor.sum(), atol=1e-12)
    centre = L2 * np.array([math.cos(anchor.sum()), math.sin(anchor.sum())])
    np.testing.assert_allclose(np.linalg.norm(region.points - centre, axis=1), L1, atol=1e-12)
    # q₁ = c − q₂ ∈ [max(q₁⁻, c − q₂⁺), min(q₁⁺, c − q₂⁻)] = [0.3, 0.9]: the arc's ends are met
    q1 = region.joints[:, 0]
    np.testing.assert_allclose([q1.min(), q1.max()], [0.3, 0.9], atol=2e-3)


def test_a_band_of_zero_width_reaches_one_point_and_bad_input_is_refused():
    arm = PlanarArm([L1, L2])
    q = np.array([0.4, 0.5])
    region = band_workspace(arm, q, q, samples=10)
    np.testing.assert_allclose(region.points, np.tile(arm.position(q), (10, 1)), atol=1e-15)
    with pytest.raises(ConfigurationError, match="q⁻ must not exceed q⁺"):
        band_workspace(arm, UPPER, LOWER)
    with pytest.raises(ConfigurationError, match="a task needs the anchor"):
        band_workspace(arm, LOWER, UPPER, task_rows=np.ones((1, 2)))
    with pytest.raises(ConfigurationError, match="no joints inside the band satisfy the task"):
        band_workspace(arm, LOWER, UPPER, task_rows=np.array([[1.0, -1.0]]), anchor=np.array([0.3, 1.0]) + [1.0, -1.0])
