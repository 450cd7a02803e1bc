"""simulate()'s compiled loop (fltve_lab.run.compiled_runs.run_simulate_loop) against its per-step loop.

The compiled loop must give the very same RunResult: traces to 1e-12 (in practice bit for bit,
the same kernels run), metrics, failure message and step, progress calls; only the timings differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from fltve_lab.run import simulate as simulate_module
from fltve_lab.numerics import planar
from fltve_lab.run import compiled_runs as runs
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate

TRACES = ("time", "q", "slack_upper", "slack_lower", "lower", "upper", "desired", "actual", "errors")


@pytest.fixture
def compiled_calls(monkeypatch):
    """Counts the calls of the compiled chunk kernel (proves which loop ran)."""
    calls = []
    kernel = runs.run_steps

    def counting(*args):
        calls.append(args[5:7])  # (first, stop) of run_steps(state, conventional, gain, dt, path, first, stop, ...)
        return kernel(*args)

    monkeypatch.setattr(runs, "run_steps", counting)
    return calls


def run_both(config: RunConfig):
    """(compiled, per-step) results of one config, each with the progress calls it made."""
    results = []
    for compiled in (True, False):
        reports: list[tuple[int, int]] = []
        result = simulate(config, compiled=compiled, progress=lambda k, total: reports.append((k, total)))
        results.append((result, reports))
    return results


def assert_same_result(compiled, per_step) -> None:
    assert compiled.config == per_step.config and compiled.robot_name == per_step.robot_name
    for name in TRACES:
        a, b = getattr(compiled, name), getattr(per_step, name)
        if b is None:
            assert a is None, name
            continue
        assert a.shape == b.shape, name
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=name)
    assert compiled.metrics == per_step.metrics
    assert compiled.failure == per_step.failure


@pytest.mark.parametrize(
    "changes",
    [
        dict(duration=20.0),
        dict(duration=20.0, posture=False),
        dict(duration=20.0, algorithm="conventional"),
        dict(duration=10.0, path="circle", width_deg=5.0),
        dict(duration=10.0, path="paper", path_scale=1.3, dt=0.02),
        dict(duration=8.0, startup="euler"),
        dict(duration=8.0, formula="euler", gain=0.05),
        dict(duration=8.0, formula="conventional", algorithm="fltve"),
        dict(duration=8.0, algorithm="conventional", formula="paper", startup="euler"),
        dict(duration=8.0, slack0=0.5),
        dict(duration=4.0, robot="planar12"),
        dict(duration=2.0, dt=0.1),
    ],
    ids=repr,
)
def test_compiled_loop_gives_the_per_step_result(changes, compiled_calls):
    config = RunConfig(**changes)
    (compiled, compiled_reports), (per_step, per_step_reports) = run_both(config)
    assert compiled_calls, "the compiled loop was not used"
    assert_same_result(compiled, per_step)
    assert compiled_reports == per_step_reports
    assert compiled.failure is None


def test_paper_run_at_one_millisecond_is_identical():
    config = RunConfig(dt=0.001, duration=16.0)
    compiled, per_step = simulate(config), simulate(config, compiled=False)
    assert_same_result(compiled, per_step)


@pytest.mark.parametrize("algorithm, gain", [("fltve", 0.3), ("conventional", 0.7)])
def test_divergence_same_step_same_message_same_traces(algorithm, gain, compiled_calls):
    config = RunConfig(algorithm=algorithm, gain=gain, duration=20.0)
    (compiled, compiled_reports), (per_step, per_step_reports) = run_both(config)
    assert compiled_calls
    assert compiled.failure is not None and compiled.failure.startswith("diverged at step")
    assert_same_result(compiled, per_step)
    assert compiled_reports == per_step_reports


@pytest.mark.parametrize("algorithm", ["fltve", "conventional"])
def test_fallback_steps_run_through_the_controller_and_the_loop_goes_on(algorithm, compiled_calls):
    # A straight arm (q = 0): J has rank 1, so the first steps need pinv (FLTVE) or lstsq
    # (conventional); the compiled loop hands each such step to controller.step and resumes.
    config = RunConfig(algorithm=algorithm, q0=(0.0,) * 6, path="circle", width_deg=30.0, duration=10.0)
    (compiled, compiled_reports), (per_step, per_step_reports) = run_both(config)
    report_every = config.steps // 200
    # a chunk that resumes off the progress grid follows a step run through controller.step
    assert any(first % report_every for first, _ in compiled_calls)
    assert_same_result(compiled, per_step)
    assert compiled_reports == per_step_reports


@pytest.mark.parametrize(
    "changes",
    [
        dict(joint_noise_std=1e-6),
        dict(nu_noise_std=1e-4),
        dict(limits="shrinking"),
        dict(task="lock:2"),
        dict(solver="pinv"),
        dict(path="target"),
    ],
    ids=repr,
)
def test_settings_the_kernel_does_not_cover_run_per_step(changes, compiled_calls):
    config = RunConfig(duration=2.0, **changes)
    result = simulate(config)
    assert not compiled_calls
    assert_same_result(result, simulate(config, compiled=False))


def test_step_us_of_one_compiled_call_is_its_wall_time_per_step():
    result = simulate(RunConfig(duration=20.0))
    steps = result.metrics.steps
    assert result.step_us > 0
    # Without progress the run is one compiled call: step_us = its wall time / K <= wall_s.
    assert result.step_us * 1e-6 * steps <= result.wall_s * (1 + 1e-9)
    assert result.step_us * 1e-6 * steps >= 0.5 * result.wall_s


@pytest.mark.parametrize("kind", ["paper", "circle"])
def test_compiled_path_samples_are_the_python_ones_bit_for_bit(kind):
    from fltve_lab.model.paths import CirclePath, PaperPath
    from fltve_lab.run.reference import path_rate

    angle = 0.7
    basis = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
    offset = np.array([1.3, -0.4])
    path = PaperPath(offset, scale=1.7, basis=basis) if kind == "paper" else CirclePath(offset, radius=0.3, period=7.0, basis=basis)
    spec = runs.planar_path(path, 2)
    point, rate, work = np.zeros(2), np.zeros(2), np.zeros(8)
    for t in np.random.default_rng(1).uniform(0, 100, size=200):
        planar.path_point(spec, t, point)
        planar.path_rate_point(spec, t, 2e-3, rate, work)
        assert np.array_equal(point, path.position(t))
        assert np.array_equal(rate, path_rate(path, t, 2e-3))


@pytest.mark.parametrize("posture", [True, False])
def test_compiled_continuous_rate_equals_the_reference_system(posture):
    from fltve_lab.run.reference import ContinuousSystem

    system = ContinuousSystem(RunConfig(dt=0.1, posture=posture))
    rate = runs.continuous_rate_function(system)
    assert rate is not None
    rng = np.random.default_rng(2)
    for _ in range(50):
        z = system.initial_state + rng.normal(scale=0.2, size=system.initial_state.size)
        t = float(rng.uniform(0, 80))
        expected = system.rate(t, z)
        np.testing.assert_allclose(rate(t, z), expected, rtol=1e-12, atol=1e-13 * np.max(np.abs(expected)))
    # the straight arm needs pinv: the compiled rate hands that evaluation to the numpy system
    straight = np.concatenate([np.zeros(6), np.ones(12)])
    np.testing.assert_allclose(rate(0.5, straight), system.rate(0.5, straight), rtol=0, atol=1e-12)

