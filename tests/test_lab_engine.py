"""The lab engine without any web server: it runs what a headless controller runs, applies
settings between steps, pauses a failing controller with the reason, and keeps memory flat."""

from __future__ import annotations

import csv
import io
import json
import math
import zipfile
from dataclasses import replace

import numpy as np
import pytest

from doubles import FAULT, FaultyKinematics
from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.pacing import MAX_LAG_S, PUBLISH_MAX_S, TICK_S
from fltve_lab.lab.recorder import RingBuffer
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.snapshot import export_zip
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import CirclePath, PaperPath
from fltve_lab.model.robots import load_robot
from fltve_lab.model.tasks import PostureTask




def headless_pair(robot, dt=0.01, gain=0.1, width_deg=15.0, posture=True):
    """FLTVE (18) and conventional (19) built from the core classes directly, and the paper's path."""
    q0 = np.array(robot.q0)
    kin = robot.kinematics
    fltve = FltveController(kin, q0, dt=dt, gain=gain, limits=ConstantBand(q0, math.radians(width_deg)),
                            task=PostureTask() if posture else None)
    conv = ConventionalController(kin, q0, dt=dt, gain=gain)
    return fltve, conv, PaperPath(kin.position(q0))


def step_headless(controllers, path, start, count, dt):
    for k in range(start, start + count):
        target = path.position(k * dt)
        for controller in controllers:
            controller.step(target)


def steps_done(engine: LabEngine, count: int, timeout: float = 30.0):
    return engine.wait_for(lambda s: s.step == count, timeout)


def test_engine_state_equals_headless_controllers_after_n_steps(make_engine, planar6):
    engine = make_engine(dt=0.01, lam=10.0)
    engine.step(400)
    snapshot = steps_done(engine, 400)
    fltve, conv, path = headless_pair(planar6)
    step_headless((fltve, conv), path, 0, 400, 0.01)
    np.testing.assert_allclose(snapshot.arms[0].state, fltve.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(snapshot.arms[1].state, conv.state, rtol=0, atol=1e-12)
    assert snapshot.time == pytest.approx(4.0)
    # The readouts are the core's quantities at t_k.
    target = path.position(4.0)
    np.testing.assert_allclose(snapshot.target, target, rtol=0, atol=1e-15)
    assert snapshot.arms[0].error == pytest.approx(np.linalg.norm(planar6.kinematics.position(fltve.q) - target), rel=1e-9)


def test_lambda_and_posture_apply_between_steps_without_restart(make_engine, planar6):
    engine = make_engine(dt=0.01, lam=10.0)
    engine.step(150)
    steps_done(engine, 150)
    engine.update(lam=5.0, posture=False)
    engine.step(150)
    snapshot = steps_done(engine, 300)
    assert snapshot.epoch == 1, "λ and posture must not restart the run"
    fltve, conv, path = headless_pair(planar6)
    step_headless((fltve, conv), path, 0, 150, 0.01)
    fltve.gain = conv.gain = 0.05
    fltve.task = None
    step_headless((fltve, conv), path, 150, 150, 0.01)
    np.testing.assert_allclose(snapshot.arms[0].state, fltve.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(snapshot.arms[1].state, conv.state, rtol=0, atol=1e-12)
    # With the posture task off FLTVE's joint sum is no longer held.
    assert snapshot.arms[0].max_drift > 1e-4


@pytest.mark.parametrize("change", [{"dt": 0.001}, {"width_deg": 10.0}, {"path": "circle"}])
def test_restart_fields_restart_from_q0(make_engine, planar6, change):
    engine = make_engine(dt=0.01)
    engine.step(50)
    steps_done(engine, 50)
    engine.update(**change)
    snapshot = engine.wait_for(lambda s: s.epoch == 2)
    assert snapshot.step == 0 and snapshot.time == 0.0
    np.testing.assert_allclose(snapshot.arms[0].q, planar6.q0, rtol=0, atol=0)
    settings = replace(LabSettings(dt=0.01), **change)
    np.testing.assert_allclose(snapshot.lower, planar6.q0 - math.radians(settings.width_deg), rtol=0, atol=1e-15)
    engine.step(20)
    snapshot = steps_done(engine, 20)
    assert snapshot.time == pytest.approx(20 * settings.dt)


def test_circle_path_runs_the_core_circle(make_engine, planar6):
    engine = make_engine(dt=0.01, path="circle")
    engine.step(100)
    snapshot = steps_done(engine, 100)
    circle = CirclePath(planar6.kinematics.position(np.array(planar6.q0)), radius=0.5)
    np.testing.assert_allclose(snapshot.target, circle.position(1.0), rtol=0, atol=1e-15)
    assert snapshot.path_curve is not None
    np.testing.assert_allclose(snapshot.path_curve[0, :2], circle.position(0.0), atol=1e-15)


def test_unstable_h_pauses_only_that_controller_and_reset_recovers(make_engine):
    # h = 0.26 lies between the stable limits of (18) (0.2397) and (19) (0.2808).
    engine = make_engine(dt=0.01, lam=26.0)
    engine.step(600)
    snapshot = steps_done(engine, 600)
    fltve, conv = snapshot.arms
    assert fltve.failure is not None and "outside the stable range (0, 0.2397)" in fltve.failure
    assert fltve.failure.startswith("FLTVE (18) paused")
    assert conv.failure is None and conv.steps == 600
    assert fltve.steps < 600, "the failed controller keeps its last good state"
    np.testing.assert_array_equal(np.isfinite(fltve.state), True)
    engine.update(lam=10.0)
    engine.reset()
    snapshot = engine.wait_for(lambda s: s.epoch == 2)
    assert [arm.failure for arm in snapshot.arms] == [None, None]
    engine.step(100)
    snapshot = steps_done(engine, 100)
    assert snapshot.arms[0].steps == 100 and snapshot.arms[0].error < 1e-4


def test_both_failing_stops_the_clock_and_pauses(planar6, fake_clock):
    engine = LabEngine(planar6, LabSettings(dt=0.1, lam=10.0, playing=True), clock=fake_clock)  # h = 1: unstable
    published = tick_like_the_engine_thread(engine, fake_clock, 1.0)
    snapshot = published[-1][1]
    assert all(arm.failure for arm in snapshot.arms) and not snapshot.playing and not engine.settings.playing
    step = snapshot.step
    fake_clock.advance(5.0)
    assert engine.tick() is None, "nothing left to play: the engine sleeps"
    assert engine.latest.step == step


def test_injected_exception_pauses_with_message(make_engine, planar6):
    kinematics = FaultyKinematics(planar6.kinematics, fail_after=10**9)
    robot = replace(planar6, kinematics=kinematics)
    engine = make_engine(robot=robot, dt=0.01)
    kinematics.calls, kinematics.fail_after = 0, 60  # warm-up done; fail during the 31st step pair
    engine.step(100)
    snapshot = engine.wait_for(lambda s: all(arm.failure for arm in s.arms))
    for arm in snapshot.arms:
        assert f"RuntimeError: {FAULT}" in arm.failure
    assert snapshot.step == 30
    assert engine.running, "the engine thread survives"


def test_target_path_follows_set_target(make_engine, planar6):
    engine = make_engine(dt=0.01, path="target")
    start = engine.latest.target.copy()
    np.testing.assert_allclose(start, planar6.kinematics.position(np.array(planar6.q0)), atol=1e-15)
    goal = start + np.array([-0.3, 0.2])
    engine.set_target(np.array([goal[0], goal[1], 0.0]))
    engine.step(500)
    snapshot = steps_done(engine, 500)
    np.testing.assert_allclose(snapshot.target, goal, rtol=0, atol=1e-15)
    assert snapshot.arms[0].error < 1e-6 < 0.3
    assert snapshot.path_curve is None
    np.testing.assert_allclose(snapshot.history.desired[-1, :2], goal, atol=1e-15)


def test_settings_are_validated_with_clear_messages():
    with pytest.raises(ConfigurationError, match=r"λ \(1/s\) must be in"):
        LabSettings(lam=-1.0)
    with pytest.raises(ConfigurationError, match="unknown path 'spiral'; choose one of: paper, circle"):
        LabSettings(path="spiral")
    with pytest.raises(ConfigurationError, match=r"unknown lab setting\(s\) \['gamma'\]"):
        LabSettings().with_(gamma=1.0)
    assert LabSettings(lam=10.0, dt=0.01).gain == pytest.approx(0.1)


def test_ring_buffer_is_bounded_and_ordered():
    ring = RingBuffer(5, 2)
    data = ring.storage
    for i in range(12):
        ring.append(np.array([i, -i]))
    assert len(ring) == 5 and ring.total == 12 and ring.storage is data
    np.testing.assert_array_equal(ring.view()[:, 0], [7, 8, 9, 10, 11])
    # Decimation is aligned to the global index and always keeps the newest row.
    np.testing.assert_array_equal(ring.indices(stride=3), [9, 11])
    np.testing.assert_array_equal(ring.view(stride=2)[:, 0], [8, 10, 11])
    with pytest.raises(ConfigurationError):
        RingBuffer(0, 3)


def test_history_memory_stays_flat_over_long_runs(make_engine):
    engine = make_engine(dt=0.1, lam=1.0)  # record every step: 600 samples fill the 60 s window
    engine.step(700)
    steps_done(engine, 700)
    rings = engine.runtime.recorder.arm_rings + [engine.runtime.recorder.shared]
    arrays = [ring.storage for ring in rings]
    sizes = [ring.storage.nbytes for ring in rings]
    engine.step(700)
    snapshot = steps_done(engine, 1400)
    assert all(ring.storage is array for ring, array in zip(rings, arrays))
    assert [ring.storage.nbytes for ring in rings] == sizes
    assert all(len(ring) == ring.capacity == 600 for ring in rings)
    # Samples are taken at t_k before each step: the window holds t = 80.0 … 139.9 s.
    assert snapshot.history.time[0] == pytest.approx(80.0)
    assert snapshot.history.time[-1] == pytest.approx(139.9)
    assert snapshot.history.time.size <= 601


def tick_like_the_engine_thread(engine: LabEngine, clock, seconds: float, max_ticks: int = 100_000):
    """Tick ``engine`` as its own thread does, on a fake clock: after each tick the clock moves by
    the delay the tick asked for (the thread's wait); a display takes every snapshot. Stops
    after ``seconds`` of the clock, or when the engine asks to sleep until a request (paused).

    Returns:
        (wall time at the start of the tick that published it, snapshot) for every snapshot
        published, in order.
    """
    published = []
    version = engine.latest.version
    end = clock() + seconds
    for _ in range(max_ticks):
        if clock() >= end:
            return published
        started = clock()
        delay = engine.tick()
        snapshot = engine.take()
        if snapshot.version != version:
            version = snapshot.version
            published.append((started, snapshot))
        if delay is None:
            return published  # paused: the thread sleeps until a request
        clock.advance(delay)
    raise AssertionError(f"{max_ticks} ticks did not cover {seconds} s of the clock")


def test_a_paused_engine_asks_to_sleep_until_a_request(planar6, fake_clock):
    engine = LabEngine(planar6, LabSettings(dt=0.001), clock=fake_clock)  # ticked here, no thread
    engine.step(5)
    assert engine.tick() is None, "paused with nothing to do: the thread waits on its event, no timeout"
    assert engine.latest.step == 5
    fake_clock.advance(10.0)
    assert engine.tick() is None and engine.latest.step == 5, "time spent paused owes no steps"
    engine.play()
    assert engine.tick() == pytest.approx(TICK_S), "playing: the next tick one period later"


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_pacing_runs_the_steps_the_clock_owes(planar6, fake_clock, speed):
    # ι = 1 ms: every 20 ms tick owes speed × 20 steps; the engine runs them all (the steps cost
    # no time on this clock), so simulated time is speed × wall time since Play, to one step.
    dt = 0.001
    engine = LabEngine(planar6, LabSettings(dt=dt, speed=speed, playing=True), clock=fake_clock)
    started = fake_clock()
    published = tick_like_the_engine_thread(engine, fake_clock, 3.0)
    assert len(published) >= 3.0 / PUBLISH_MAX_S, "snapshots at the display's pace, not only at the end"
    for wall, snapshot in published:
        assert abs(snapshot.time - speed * (wall - started)) <= dt * (1 + 1e-9), (wall - started, snapshot.time)
    wall, last = published[-1]
    assert wall - started > 2.9
    np.testing.assert_allclose(last.stats.ratio, 1.0, atol=dt / 2.0)  # one step in a 2 s window
    np.testing.assert_allclose(last.stats.steps_per_s, speed / dt, rtol=1e-3)
    assert not last.stats.behind and last.stats.dropped_s == 0.0 and not engine.behind


class _SlowKinematics(FaultyKinematics):
    """Each Jacobian evaluation takes 2 ms of the engine's clock."""

    def __init__(self, inner, clock):
        super().__init__(inner, fail_after=10**9)
        self.clock = clock

    def position_and_jacobian(self, q):
        self.clock.advance(0.002)
        return self.inner.position_and_jacobian(q)


def test_reports_behind_real_time_honestly(planar6, fake_clock):
    # Two controllers × 2 ms = 4 ms per step at ι = 1 ms; the step budget of a tick is
    # 0.7 × 20 ms = 14 ms, checked every 8 steps: a tick runs 8 steps in 32 ms, so simulated
    # time runs at 8/32 = 1/4 of real time, 250 steps/s, and the debt beyond 0.25 s is dropped.
    robot = replace(planar6, kinematics=_SlowKinematics(planar6.kinematics, fake_clock))
    engine = LabEngine(robot, LabSettings(dt=0.001, playing=True), clock=fake_clock)
    published = tick_like_the_engine_thread(engine, fake_clock, 3.0)
    behind = [snapshot for _, snapshot in published if snapshot.stats.behind]
    assert behind, "the page is told it is behind real time"
    first_wall = next(wall for wall, snapshot in published if snapshot.stats.behind)
    assert first_wall - published[0][0] < 1.0  # said within a second (the ratio needs 0.5 s of window)
    last = published[-1][1]
    np.testing.assert_allclose(last.stats.ratio, 0.25, rtol=0.02)
    np.testing.assert_allclose(last.stats.steps_per_s, 250.0, rtol=0.02)
    assert engine.behind
    # Owed 1 s per wall second, ran 0.25 s; the debt is capped at MAX_LAG_S and the rest dropped.
    np.testing.assert_allclose(last.stats.dropped_s, 0.75 * 3.0 - MAX_LAG_S, atol=0.1)


def test_export_writes_both_controllers_in_save_trace_format(make_engine):
    engine = make_engine(dt=0.01, path="target", lam=8.0)
    engine.step(300)
    snapshot = steps_done(engine, 300)
    archive = zipfile.ZipFile(io.BytesIO(export_zip(engine.request_export().result(5))))
    assert sorted(archive.namelist()) == ["conventional.csv", "fltve.csv", "lab.json"]
    for index, name in enumerate(("fltve", "conventional")):
        text = archive.read(f"{name}.csv").decode()
        header, body = text.split("\n", 1)
        settings = json.loads(header.removeprefix("# settings: "))
        assert settings["settings"]["algorithm"] == name
        assert settings["settings"]["path"] == "target"
        assert settings["settings"]["gain"] == pytest.approx(0.08)
        assert settings["steps"] == 300
        rows = list(csv.DictReader(io.StringIO(body)))
        assert len(rows) == 300  # samples at t = 0 … 2.99 s (every ι = 0.01 s)
        assert ("gamma1" in rows[0]) == (name == "fltve")
        q_last = np.array([float(rows[-1][f"q{i + 1}"]) for i in range(6)])
        np.testing.assert_allclose(q_last, snapshot.history.arms[index].q[-1], rtol=0, atol=1e-15)
    lab = json.loads(archive.read("lab.json"))
    assert lab["lab_settings"]["path"] == "target" and lab["h"] == pytest.approx(0.08)


# ------------------------------------------------------------------ beyond the paper (issue 6)


def headless_run(config, robot, steps):
    """Both of the core's controllers for ``config`` (build_controller/build_path), stepped."""
    from fltve_lab.run.config import build_controller, build_path

    q0 = np.array(robot.q0)
    fltve = build_controller(config, robot, q0)
    conv = build_controller(config.with_(algorithm="conventional", formula=None), robot, q0)
    path = build_path(config, robot, q0)
    step_headless((fltve, conv), path, 0, steps, config.dt)
    return fltve, conv


def test_switching_to_arm7_runs_what_build_controller_builds(make_engine):
    from fltve_lab.run.config import RunConfig

    engine = make_engine(dt=0.01)
    engine.step(30)
    steps_done(engine, 30)
    engine.update(robot="arm7", width_deg=30.0)
    snapshot = engine.wait_for(lambda s: s.epoch == 2, timeout=60)
    assert snapshot.robot.name == "arm7" and snapshot.robot.n == 7 and not snapshot.robot.planar
    engine.step(2000)
    snapshot = steps_done(engine, 2000)
    arm7 = load_robot("arm7")
    config = RunConfig(robot="arm7", dt=0.01, gain=0.1, width_deg=30.0, posture=True, q0=tuple(arm7.q0))
    fltve, conv = headless_run(config, arm7, 2000)
    np.testing.assert_allclose(snapshot.arms[0].state, fltve.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(snapshot.arms[1].state, conv.state, rtol=0, atol=1e-12)
    # At the spatial default width (30°) arm7 tracks the paper's path inside its band.
    assert snapshot.arms[0].failure is None and snapshot.arms[0].error < 1e-8
    assert snapshot.arms[0].max_violation < -math.radians(5.0)


def test_a_locked_joint_stays_at_its_value(make_engine, planar6):
    engine = make_engine(dt=0.01, task="lock:3")
    engine.step(2000)
    snapshot = steps_done(engine, 2000)
    q3 = snapshot.history.arms[0].q[:, 2]
    np.testing.assert_allclose(q3, planar6.q0[2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(snapshot.arms[0].q[2], planar6.q0[2], rtol=0, atol=1e-9)
    assert snapshot.arms[0].max_drift < 1e-9 < snapshot.arms[1].max_drift  # the baseline lets q3 move
    assert snapshot.task.quantity == "q3" and snapshot.arms[0].error < 1e-7
    np.testing.assert_array_equal(snapshot.task.A, [[0, 0, 1, 0, 0, 0]])


def test_a_task_change_applies_at_once_like_the_core(make_engine, planar6):
    from fltve_lab.run.config import RunConfig, build_controller, build_path
    from fltve_lab.model.tasks import CoupleJointsTask

    engine = make_engine(dt=0.01)
    engine.step(200)
    steps_done(engine, 200)
    engine.update(task="couple:2,4")
    engine.step(1300)
    snapshot = steps_done(engine, 1500)
    assert snapshot.epoch == 1, "a task change must not restart the run"
    assert engine.runtime.fltve.task == CoupleJointsTask(1, 3)
    config = RunConfig(dt=0.01, gain=0.1)
    q0 = np.array(planar6.q0)
    fltve, path = build_controller(config, planar6, q0), build_path(config, planar6, q0)
    step_headless((fltve,), path, 0, 200, 0.01)
    fltve.task = CoupleJointsTask(1, 3)
    step_headless((fltve,), path, 200, 1300, 0.01)
    np.testing.assert_allclose(snapshot.arms[0].state, fltve.state, rtol=0, atol=1e-12)
    # Once the multistep transient of the change has decayed (parasitic roots ≈ 0.91), q2 − q4 is held.
    history = snapshot.history
    late = history.time >= 10.0
    difference = history.arms[0].q[late, 1] - history.arms[0].q[late, 3]
    np.testing.assert_allclose(difference, difference[0], rtol=0, atol=1e-9)
    assert snapshot.task.quantity == "q2 − q4" and snapshot.arms[0].max_drift > 1e-6  # the transient counts


def test_the_shrinking_band_is_the_cores_and_is_respected(make_engine, planar6):
    from fltve_lab.model.limits import ShrinkingBand

    # ±30° → ±15°: the paper's path stays feasible (from ±15° to ±7.5° it is not: FLTVE, like the
    # headless core run, then leaves the band by 8°).
    engine = make_engine(dt=0.01, limits="shrinking", width_deg=30.0)
    engine.step(1500)
    snapshot = steps_done(engine, 1500)
    w = math.radians(30.0)
    band = ShrinkingBand(np.array(planar6.q0), w, w / 2, time_constant=10.0)
    lower, upper = band.bounds(15.0)
    np.testing.assert_allclose(snapshot.lower, lower, rtol=0, atol=1e-15)
    np.testing.assert_allclose(snapshot.upper, upper, rtol=0, atol=1e-15)
    history = snapshot.history
    expected = np.array([band.bounds(t)[1] for t in history.time])
    np.testing.assert_allclose(history.upper, expected, rtol=0, atol=1e-15)
    assert history.upper[0, 0] - history.upper[-1, 0] > math.radians(5.0), "the band moved"
    assert snapshot.arms[0].max_violation <= 1e-9, "FLTVE stays inside the moving band"
    np.testing.assert_allclose(snapshot.arms[0].margin_upper, upper - snapshot.arms[0].q, rtol=0, atol=0)


def test_noise_settings_reach_the_controllers_at_once(make_engine, planar6):
    from fltve_lab.run.config import RunConfig

    engine = make_engine(dt=0.01)
    noise = dict(joint_noise_std=1e-5, nu_noise_std=1e-3, nu_constant=2e-4, nu_periodic_amplitude=1e-3,
                 nu_periodic_period=4.0, seed=7)
    engine.update(**noise)
    engine.step(300)
    snapshot = steps_done(engine, 300)
    assert snapshot.epoch == 1, "disturbances apply without a restart"
    for arm in engine.runtime.arms:
        disturbance = arm.controller.disturbance
        assert {name: getattr(disturbance, name) for name in noise} == noise
    config = RunConfig(dt=0.01, gain=0.1, **noise)
    fltve, conv = headless_run(config, planar6, 300)
    np.testing.assert_allclose(snapshot.arms[0].state, fltve.state, rtol=0, atol=1e-12)
    np.testing.assert_allclose(snapshot.arms[1].state, conv.state, rtol=0, atol=1e-12)
    assert snapshot.arms[0].error > 1e-7, "the noise is felt"
    engine.update(joint_noise_std=0.0, nu_noise_std=0.0, nu_constant=0.0, nu_periodic_amplitude=0.0)
    engine.wait_for(lambda s: s.settings.joint_noise_std == 0.0)
    engine.step(1)
    steps_done(engine, 301)
    assert all(arm.controller.disturbance is None for arm in engine.runtime.arms)


def test_formula_choice_changes_the_fltve_formula_only(make_engine):
    from fltve_lab.formulas import CONVENTIONAL, EULER
    from fltve_lab.lab.gui import h_status

    engine = make_engine(dt=0.01)
    engine.update(formula="euler")
    snapshot = engine.wait_for(lambda s: s.epoch == 2)
    assert engine.runtime.fltve.formula is EULER and engine.runtime.arms[1].controller.formula is CONVENTIONAL
    assert engine.runtime.configs["fltve"].formula_name == "euler"
    # h = 0.26: beyond the paper's formula (h < 0.2397), inside Euler's (h < 2) and (19)'s (h < 0.2808).
    assert h_status(LabSettings(lam=26.0, formula="paper"))[1] is True
    line, warns = h_status(LabSettings(lam=26.0, formula="euler"))
    assert warns is False and "h < 2.0000 (FLTVE, euler)" in line
    assert snapshot.settings.formula == "euler"


def test_the_dragged_target_is_kept_within_reach(make_engine, planar6):
    from fltve_lab.lab.snapshot import REACH_FRACTION

    engine = make_engine(dt=0.01, path="target")
    reach = engine.latest.robot.reach
    assert reach == pytest.approx(6.0)
    placed = engine.set_target(np.array([40.0, -30.0, 0.0]))
    np.testing.assert_allclose(np.linalg.norm(placed[:2]), REACH_FRACTION * reach, rtol=1e-12)
    np.testing.assert_allclose(placed[:2] / np.linalg.norm(placed[:2]), [0.8, -0.6], rtol=1e-12)
    engine.step(1)
    snapshot = steps_done(engine, 1)
    assert np.linalg.norm(snapshot.target - snapshot.robot.base[:2]) <= REACH_FRACTION * reach * (1 + 1e-12)
    assert snapshot.target_clamped
    inside = np.array([1.0, 2.0, 0.0])
    np.testing.assert_allclose(engine.set_target(inside), inside, rtol=0, atol=0)


def test_refused_changes_leave_the_run_alone(make_engine):
    engine = make_engine(dt=0.01)
    with pytest.raises(ConfigurationError, match=r"joint index 9 out of range; this robot has joints 1\.\.6"):
        engine.update(task="lock:9")
    engine.update(robot="no-such-robot")
    snapshot = engine.wait_for(lambda s: s.message is not None)
    assert snapshot.message.startswith("not applied: unknown robot 'no-such-robot'")
    assert snapshot.robot.name == "planar6" and engine.settings.robot == "planar6" and snapshot.epoch == 1
