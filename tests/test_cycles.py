"""Cycle metrics of a periodic path (issue 14): analytic traces, the paths' periods, `run --json`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from fltve_lab.cli import main
from fltve_lab.run.cycles import CycleMetrics, cycle_metrics, path_period, per_cycle
from fltve_lab.model.paths import CirclePath, PaperPath, TargetPath, make_path


def test_the_paper_path_repeats_every_48_s_and_no_sooner():
    path = PaperPath(np.array([0.5, -0.2]))
    assert path_period(path) == 48.0
    for t in (0.0, 3.7, 11.0, 29.9):
        np.testing.assert_allclose(path.position(t + 48.0), path.position(t), rtol=0, atol=1e-14)
    # 16 s and 24 s alone are not periods of the printed curve
    assert np.linalg.norm(path.position(5.0 + 16.0) - path.position(5.0)) > 0.1
    assert np.linalg.norm(path.position(5.0 + 24.0) - path.position(5.0)) > 0.1


def test_circle_has_its_period_and_a_target_none():
    circle = CirclePath(np.zeros(2), radius=0.5, period=16.0)
    assert path_period(circle) == 16.0
    np.testing.assert_allclose(circle.position(16.0 + 2.0), circle.position(2.0), atol=1e-14)
    assert path_period(TargetPath(np.zeros(2))) is None
    assert path_period(make_path("target", np.zeros(2))) is None


def test_cycle_metrics_of_an_analytic_trace():
    """q(t) = sin(2πt/P) + d t: each period changes q by exactly d P; a margin that grows by cycle."""
    dt, period, drift = 0.01, 4.0, 1e-3
    t = np.arange(0, 4 * period + 2.5 + dt / 2, dt)  # 4 full cycles and a half-done fifth
    q = np.column_stack([np.sin(2 * np.pi * t / period) + drift * t, -0.5 * drift * t])
    metrics = cycle_metrics(q, dt, period)
    assert metrics.cycles == 4
    np.testing.assert_allclose(metrics.cycle_change, drift * period, rtol=1e-9)
    upper = np.full_like(q, 1.0 + 2.5 * drift * period)
    lower = np.full_like(q, -10.0)
    cycles = per_cycle(q, lower, upper, dt, period)
    np.testing.assert_allclose(cycles.joint_change, np.full(4, drift * period), rtol=1e-9)
    # worst margin in cycle k: max of sin + d t − upper over [(k−1)P, kP], i.e. near t = kP − 3P/4 or the end
    expected = [np.max(q[round((k - 1) * period / dt): round(k * period / dt) + 1, 0] - upper[0, 0]) for k in range(1, 5)]
    np.testing.assert_allclose(cycles.worst_margin, expected, rtol=0, atol=0)
    assert cycles.worst_margin[0] < 0 < cycles.worst_margin[3]


def test_no_period_gives_none_and_a_short_run_zero_cycles():
    q = np.zeros((101, 2))
    assert cycle_metrics(q, 0.01, None) == CycleMetrics(None, None)
    assert cycle_metrics(q, 0.01, 48.0) == CycleMetrics(0, None)


def _run_json(capsys, *args) -> dict:
    assert main(["run", "--json", *args]) == 0
    return json.loads(capsys.readouterr().out)


def test_run_json_has_the_same_keys_for_every_path(capsys):
    paper = _run_json(capsys, "--duration", "100")
    circle = _run_json(capsys, "--path", "circle", "--duration", "40")
    target = _run_json(capsys, "--path", "target", "--duration", "1")
    assert set(paper) == set(circle) == set(target)
    assert paper["cycles"] == 2 and paper["cycle_change"] > 1e-3  # the paper's scheme: not repeatable
    assert circle["cycles"] == 2 and circle["cycle_change"] >= 0
    assert target["cycles"] is None and target["cycle_change"] is None
    pulled = _run_json(capsys, "--duration", "100", "--home-gain", "0.1")
    assert pulled["settings"]["home_gain"] == 0.1
    assert pulled["cycle_change"] < paper["cycle_change"] / 5


def test_tracker_observing_step_by_step_equals_cycle_metrics_of_the_trace():
    from fltve_lab.run.cycles import CycleTracker

    dt, period = 0.01, 0.37  # P/ι = 37: the ends are at steps 37, 74, 111, …
    t = np.arange(0, 5 * period + 0.1, dt)
    q = np.column_stack([np.cos(2 * np.pi * t / period) + 0.02 * t ** 2, np.sin(t)])
    tracker = CycleTracker(dt, period, q[0])
    for step in range(1, len(t)):
        tracker.observe(step, q[step])
        np.testing.assert_equal(tracker.metrics, cycle_metrics(q[: step + 1], dt, period))
    assert tracker.metrics.cycles == 5
    assert CycleTracker(dt, None, q[0]).metrics == CycleMetrics(None, None)
