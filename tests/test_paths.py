"""Desired paths and the online backward difference."""

import numpy as np
import pytest

from fltve_lab.errors import ConfigurationError
from fltve_lab.model.paths import BackwardDifference, CirclePath, PaperPath, TargetPath, make_path


def test_paper_path_as_printed():
    c = np.array([1.0, 2.0])
    path = PaperPath(c)
    np.testing.assert_allclose(path.position(0.0), c, atol=1e-15)
    # t = 4 s: sin(π/2) = 1, cos(π/3) = 1/2, sin(π/3) = √3/2 → x = 6·½/10, y = 3·(4/3)·(√3/2)/10.
    np.testing.assert_allclose(path.position(4.0), c + [0.3, 0.4 * np.sqrt(3) / 2], rtol=1e-14)
    # Period 48 s (lcm of 16 and 24).
    np.testing.assert_allclose(path.position(7.3 + 48), path.position(7.3), atol=1e-12)


def test_paper_path_in_a_plane_of_a_spatial_task():
    basis = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    path = PaperPath(np.zeros(3), scale=0.5, basis=basis)
    np.testing.assert_allclose(path.position(4.0), [0.0, 0.15, 0.1 * np.sqrt(3)], rtol=1e-14)
    with pytest.raises(ConfigurationError, match=r"basis must have shape \(2, 3\)"):
        PaperPath(np.zeros(3), basis=np.eye(2))


def test_circle_starts_at_offset_and_keeps_its_radius():
    c = np.array([0.5, -1.0])
    path = CirclePath(c, radius=0.3, period=10.0)
    np.testing.assert_allclose(path.position(0.0), c, atol=1e-15)
    centre = c - [0.3, 0.0]
    for t in np.linspace(0, 10, 17):
        np.testing.assert_allclose(np.linalg.norm(path.position(t) - centre), 0.3, rtol=1e-14)
    np.testing.assert_allclose(path.position(5.0), c - [0.6, 0.0], atol=1e-14)


def test_backward_difference_is_the_papers_third_order_formula():
    dt = 0.1
    diff = BackwardDifference(dt)
    cubic = lambda t: np.array([2 * t**3 - t, 1.0 + t**2])  # noqa: E731
    rates = [diff.push(cubic(k * dt)) for k in range(6)]
    np.testing.assert_allclose(rates[0], [0.0, 0.0])  # start-up: at rest
    np.testing.assert_allclose(rates[1], (cubic(dt) - cubic(0)) / dt, rtol=1e-14)  # first order
    # From four samples on it is exact for cubics: d/dt at t = 5ι.
    np.testing.assert_allclose(rates[5], [6 * (5 * dt) ** 2 - 1, 2 * 5 * dt], rtol=1e-12)


def test_backward_difference_error_is_third_order():
    def error(dt: float) -> float:
        diff = BackwardDifference(dt)
        for k in range(4):
            rate = diff.push(np.array([np.sin(1 + (k - 3) * dt)]))
        return abs(rate[0] - np.cos(1.0))

    np.testing.assert_allclose(np.log2(error(0.02) / error(0.01)), 3.0, atol=0.05)


def test_estimate_does_not_store():
    diff = BackwardDifference(0.5)
    diff.push(np.array([1.0]))
    np.testing.assert_allclose(diff.estimate(np.array([2.0])), [2.0])
    np.testing.assert_allclose(diff.estimate(np.array([3.0])), [4.0])


def test_target_path_follows_the_user_and_checks_shape():
    target = TargetPath(np.array([1.0, 1.0]))
    target.set_target(np.array([2.0, -1.0]))
    np.testing.assert_allclose(target.position(123.0), [2.0, -1.0])
    with pytest.raises(ConfigurationError, match="target must be 2 finite numbers"):
        target.set_target(np.array([1.0, np.nan]))


def test_unknown_path_and_bad_sampling_gap():
    with pytest.raises(ConfigurationError, match="unknown path 'spiral'; choose one of: paper, circle"):
        make_path("spiral", np.zeros(2))
    with pytest.raises(ConfigurationError, match="sampling gap must be positive"):
        BackwardDifference(0.0)
