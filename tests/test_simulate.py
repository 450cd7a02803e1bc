"""Headless runs: metrics definitions, the paper's default experiment, traces on disk."""

import csv
import json

import numpy as np
import pytest

from fltve_lab.control.controllers import SOLVERS
from fltve_lab.errors import ConfigurationError, UnknownChoice
from fltve_lab.formulas import FORMULAS
from fltve_lab.model.limits import LIMIT_CHOICES
from fltve_lab.model.paths import PATH_CHOICES
from fltve_lab.run.config import RunConfig
from fltve_lab.run.results import compute_metrics, save_trace
from fltve_lab.run.simulate import simulate


def test_metrics_on_a_hand_made_trace():
    q = np.array([[0.0, 1.0], [0.1, 1.0], [0.3, 0.8], [0.2, 1.2]])
    lower = np.full_like(q, -0.25) + [0.0, 0.75]
    upper = np.full_like(q, 0.25) + [0.0, 0.75]
    errors = np.array([4.0, 1.0, 3.0])
    metrics = compute_metrics(q, lower, upper, errors)
    assert metrics.steps == 3
    # Last half of K = 3 errors: indices 1, 2.
    np.testing.assert_allclose([metrics.steady_error_median, metrics.steady_error_max], [2.0, 3.0])
    # Joint 1 at 0.3 exceeds 0.25 by 0.05; joint 2 at 1.2 exceeds 1.0 by 0.2.
    np.testing.assert_allclose(metrics.max_limit_violation, 0.2, rtol=1e-12)
    # Joint sums 1.0, 1.1, 1.1, 1.4 → drift 0.4.
    np.testing.assert_allclose(metrics.max_posture_drift, 0.4, rtol=1e-12)


@pytest.fixture(scope="module")
def paper_runs():
    """Section V settings, 24 s (half the path's period) to keep CI short."""
    return {name: simulate(RunConfig(algorithm=name, duration=24.0)) for name in ("fltve", "conventional")}


def test_default_fltve_run_meets_the_papers_claims(paper_runs):
    metrics = paper_runs["fltve"].metrics
    assert metrics.steps == 2400
    assert 1e-10 < metrics.steady_error_median < 1e-8  # "around 1e-9" at ι = 0.01 s
    assert metrics.max_posture_drift < 1e-8
    assert metrics.max_limit_violation < 0


def test_conventional_tracks_as_well_but_drifts_in_posture(paper_runs):
    fltve, conventional = paper_runs["fltve"].metrics, paper_runs["conventional"].metrics
    np.testing.assert_allclose(conventional.steady_error_median, fltve.steady_error_median, rtol=0.5)
    assert conventional.max_posture_drift > 0.1


def test_traces_are_consistent(paper_runs):
    result = paper_runs["fltve"]
    np.testing.assert_allclose(result.time[-1], 24.0)
    np.testing.assert_allclose(result.errors, np.linalg.norm(result.actual[1:] - result.desired[1:], axis=1))
    np.testing.assert_allclose(result.q[0], [3 * np.pi / 4, -np.pi / 2, -np.pi / 4, np.pi / 6, np.pi / 3, -np.pi / 6])
    np.testing.assert_allclose(result.upper - result.lower, 2 * np.pi / 12)
    assert result.step_us > 0 and result.wall_s > 0


def test_csv_and_npz_traces_round_trip(paper_runs, tmp_path):
    result = paper_runs["fltve"]
    save_trace(result, tmp_path / "run.csv")
    with (tmp_path / "run.csv").open() as handle:
        settings = json.loads(handle.readline().removeprefix("# settings: "))
        rows = list(csv.DictReader(handle))
    assert settings["settings"]["dt"] == 0.01 and settings["steps"] == 2400
    assert len(rows) == 2401
    np.testing.assert_allclose(float(rows[100]["q3"]), result.q[100, 2], rtol=1e-15)
    np.testing.assert_allclose(float(rows[100]["error"]), result.errors[99], rtol=1e-15)
    np.testing.assert_allclose(float(rows[7]["gamma6"]), result.slack_upper[7, 5], rtol=1e-15)
    save_trace(result, tmp_path / "run.npz")
    data = np.load(tmp_path / "run.npz")
    np.testing.assert_allclose(data["desired_y"], result.desired[:, 1])
    with pytest.raises(ConfigurationError, match=r"--out must end in .csv or .npz, got 'run.txt'"):
        save_trace(result, tmp_path / "run.txt")


def test_a_diverging_run_stops_and_says_why():
    result = simulate(RunConfig(gain=0.3, duration=20.0))
    assert result.failure is not None and "outside the stable range" in result.failure
    assert result.metrics.steps < 2000
    assert np.all(np.isfinite(result.q))


@pytest.mark.parametrize(
    "changes, message",
    [
        (dict(dt=0.0), r"sampling gap --dt \(s\) must be a positive number, got 0.0"),
        (dict(duration=-1.0), r"--duration \(s\) must be a positive number"),
        (dict(algorithm="pid"), "unknown algorithm 'pid'; choose one of: fltve, conventional"),
        (dict(width_deg=-5.0), "--width-deg must be between 0 and 180 degrees"),
        (dict(path="spiral"), "unknown path 'spiral'; choose one of: paper, circle"),
    ],
)
def test_bad_settings_are_refused(changes, message):
    with pytest.raises(ConfigurationError, match=message):
        RunConfig(**changes)


@pytest.mark.parametrize(
    "changes, setting, value, choices",
    [
        (dict(path="spiral"), "path", "spiral", PATH_CHOICES),
        (dict(solver="qr"), "solver", "qr", SOLVERS),
        (dict(limits="wobbly"), "limits", "wobbly", LIMIT_CHOICES),
        (dict(formula="rk4"), "formula", "rk4", tuple(FORMULAS)),
    ],
)
def test_an_unknown_choice_carries_the_setting_the_value_and_every_valid_choice(changes, setting, value, choices):
    with pytest.raises(UnknownChoice) as caught:
        RunConfig(**changes)
    error = caught.value
    assert (error.setting, error.value, error.choices) == (setting, value, choices)
    assert str(error) == f"unknown {setting} {value!r}; choose one of: {', '.join(choices)}"
    assert isinstance(error, ConfigurationError)  # what the CLI and the lab catch


def test_metrics_of_a_window_use_the_runs_own_joint_sum():
    q = np.array([[0.5, 0.5], [0.6, 0.5]])  # a window whose first row is not q(t₀)
    band = np.ones_like(q)
    metrics = compute_metrics(q, -band, band, np.array([1.0]), reference_sum=0.9)
    np.testing.assert_allclose(metrics.max_posture_drift, 0.2, rtol=1e-12)


def test_target_path_holds_the_start_headless():
    result = simulate(RunConfig(path="target", duration=2.0))
    np.testing.assert_allclose(result.desired, np.broadcast_to(result.desired[0], result.desired.shape))
    assert result.metrics.steady_error_median < 1e-12  # already there, and nothing moves it
