"""The display path's frame budget (issue 12): what a frame sends, what waits for the slow layer.

A frame (every display period) sends the arms' joint frames, the limit marks, the target and
the status line; the slow layer (charts, traces, readouts, alerts, controls following the
engine) at most every ``SLOW_PERIOD_S`` and every ``SLOW_EVERY`` frames, with a history the
engine rebuilds at the same rate. Everything here runs on injected clocks (the engine's and the
view's), with a viser server and no tab: the messages a frame queues are captured with viser's
own message-recording hook, counted per GUI element and checked against the snapshots.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser
from viser import _messages

from fltve_lab.model.kinematics import PlanarArm
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.inputs import uuid_of
from fltve_lab.lab.pacing import HISTORY_PERIOD_S, MANY, TICK_S, tick_period
from fltve_lab.lab.recorder import Recorder, end_effectors
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.views import SLOW_EVERY, SLOW_PERIOD_S, LabView
from fltve_lab.model.robots import load_robot

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

FRAME_S = 0.04


class FakeClock:
    """A wall clock moved by hand."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


class Page:
    """One session's page on a viser server without tabs; ``frame()`` is one display frame."""

    def __init__(self, robot, **settings):
        self.clock = FakeClock()
        self.engine = LabEngine(robot, LabSettings(**settings), clock=self.clock)
        self.server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        self.messages: list = []
        # A recording filter that keeps nothing: it is shown every message the page queues.
        self.server._websock_server.get_message_serializer(lambda message: self.messages.append(message) and False)
        self.view = LabView(self.server, self.engine, 25.0, clock=self.clock)
        self.snapshots = []

    def frame(self) -> list:
        """Two engine ticks (20 ms each), then the display pushes the snapshot; the messages."""
        for _ in range(2):
            self.clock.now += FRAME_S / 2 + 1e-9
            self.engine.tick()
        snapshot = self.engine.take()
        self.snapshots.append(snapshot)
        self.messages.clear()
        assert self.view.push(snapshot), self.view.last_error
        return list(self.messages)

    def updates_of(self, handle, messages: list) -> int:
        """How many of ``messages`` update the GUI element ``handle``."""
        uuid = uuid_of(handle)
        return sum(1 for m in messages if isinstance(m, _messages.GuiUpdateMessage) and m.uuid == uuid)

    def close(self) -> None:
        self.server.stop()


@pytest.fixture
def page(planar6):
    made = []

    def make(**settings) -> Page:
        made.append(Page(planar6, **settings))
        return made[-1]

    yield make
    for page in made:
        page.close()


def test_every_frame_sends_the_arms_and_status_and_the_readouts_only_at_the_slow_rate(page):
    lab = page(dt=0.01, lam=10.0)
    lab.engine.play()
    lab.frame()  # the first frame after Play: the slow layer (a new epoch of playing)
    frames = [lab.frame() for _ in range(30)]  # 1.2 s of wall (view) and simulated time
    gui = lab.view.gui
    status = [lab.updates_of(gui.status, m) for m in frames]
    readouts = [lab.updates_of(gui.readouts, m) for m in frames]
    chart = [lab.updates_of(lab.view.plots.error.handle, m) for m in frames]
    orientations = [sum(isinstance(x, _messages.SetOrientationMessage) for x in m) for m in frames]
    assert status == [1] * 30  # the frame the benchmark counts: one status line each
    assert min(orientations) == 12  # 6 moving joints × 2 arms, every frame
    # Slow frames: a new history (rebuilt every 200 ms by the engine) and ≥ 0.2 s since the last.
    slow = [i for i, count in enumerate(chart) if count]
    assert slow == [i for i, count in enumerate(readouts) if count]
    assert len(slow) == 6  # 30 frames × 40 ms = 1.2 s at 5 Hz
    assert all(b - a == round(SLOW_PERIOD_S / FRAME_S) for a, b in zip(slow, slow[1:]))
    assert sum(len(m) for i, m in enumerate(frames) if i not in slow) / (30 - len(slow)) <= 16


def test_unchanged_readouts_and_alerts_are_not_re_sent(page):
    lab = page(dt=0.01, lam=10.0)
    lab.engine.step(5)
    lab.frame()
    # A wish (the baseline checkbox) redraws the slow layer of the same paused lab at once ...
    lab.view.scene.set_baseline_visible(False)
    lab.view.plots.set_baseline_visible(False)
    messages = lab.frame()
    gui = lab.view.gui
    assert lab.updates_of(lab.view.plots.error.handle, messages) >= 1  # the charts restyled
    # ... and sends neither readouts nor alerts, whose text did not change.
    assert lab.updates_of(gui.readouts, messages) == 0
    assert lab.updates_of(gui.alert, messages) == 0
    assert lab.updates_of(gui.h_line, messages) == 0


def test_a_slow_frame_shows_the_newest_sample_and_windows_cover_the_data(page):
    lab = page(dt=0.01, lam=10.0)
    lab.engine.play()
    built_at = {}  # id(history) → the step of the snapshot that brought it first
    checked = 0
    for _ in range(400):  # 16 s
        slow = lab.view.slow_frames
        lab.frame()
        snapshot = lab.snapshots[-1]
        built_at.setdefault(id(snapshot.history), snapshot.step)
        if lab.view.slow_frames > slow and snapshot.history.time.size:  # the charts now show this history
            checked += 1
            t = snapshot.history.time
            # The newest recorded sample is the state before the last step taken when the
            # history was built: t = (k − 1) ι.
            assert t[-1] == pytest.approx((built_at[id(snapshot.history)] - 1) * 0.01, abs=1e-9)
            assert snapshot.time - t[-1] <= HISTORY_PERIOD_S + FRAME_S  # at most a slow period behind
            for chart in (lab.view.plots.error, lab.view.plots.joints, lab.view.plots.joint_sum,
                          lab.view.plots.slack.chart):
                x = chart.handle.data[0]
                assert x[-1] == pytest.approx(t[-1], abs=1e-12)  # the newest sample is drawn
                low, high = chart.window
                assert low <= x[0] and x[-1] <= high  # and inside the chart's x range
    assert checked >= 70  # 16 s at 5 Hz, minus the first frames
    last = lab.snapshots[-1]
    lab.engine.pause()
    lab.frame()  # paused: the slow layer at once, with everything recorded
    x = lab.view.plots.error.handle.data[0]
    assert x[-1] == pytest.approx((lab.engine.latest.step - 1) * 0.01, abs=1e-9)
    assert x[-1] >= last.history.time[-1]


def test_the_engine_rebuilds_the_history_at_most_every_history_period(page):
    lab = page(dt=0.01, lam=10.0)
    lab.engine.play()
    lab.frame()
    for _ in range(50):
        lab.frame()
    histories = [s.history for s in lab.snapshots[1:]]
    changes = [i for i in range(1, len(histories)) if histories[i] is not histories[i - 1]]
    gaps = np.diff(changes) * FRAME_S
    np.testing.assert_allclose(gaps, HISTORY_PERIOD_S, atol=1e-9)
    # a change (λ) publishes a fresh history at once
    before = lab.engine.latest.history
    lab.engine.update(lam=12.0)
    lab.clock.now += 1e-3
    lab.engine.tick()
    assert lab.engine.latest.history is not before


def test_a_saturated_display_refreshes_the_slow_layer_every_third_frame(page):
    lab = page(dt=0.01, lam=10.0)
    lab.engine.play()
    lab.frame()
    slow = []
    for _ in range(24):  # frames 0.4 s apart (2.5 per second): every history is new
        for _ in range(20):
            lab.clock.now += TICK_S + 1e-9
            lab.engine.tick()
        lab.messages.clear()
        before = lab.view.slow_frames
        assert lab.view.push(lab.engine.take())
        slow.append(lab.view.slow_frames > before)
    assert slow == [False, False, True] * 8
    assert SLOW_EVERY == 3


def test_a_reload_of_a_session_with_both_baselines_builds_its_page(page):
    lab = page(dt=0.01, lam=10.0, baseline="both")
    lab.frame()
    assert len(lab.view.plots.error.handle.data) == len(lab.view.plots.error.handle.series) == 4


@pytest.mark.parametrize("robot_name", ["planar6", "ur5"])
def test_recorded_kinematics_equal_one_kinematics_call_per_sample(robot_name):
    robot = load_robot(robot_name)
    kin = robot.kinematics
    n, axes = len(robot.q0), [0, 1] if robot_name == "planar6" else [0, 1, 2]
    rng = np.random.default_rng(7)
    recorder = Recorder(kin, n, axes, np.zeros(3), 2, 0.01)
    samples = []
    for k in range(250):
        q = np.asarray(robot.q0) + rng.normal(scale=0.3, size=n)
        states = [np.concatenate([q, rng.random(2 * n)]), q + 0.01]
        target = rng.normal(size=len(axes))
        recorder.record(k * 0.01, target, q - 1.0, q + 1.0, states, np.ones(n))
        samples.append((states, target))
        if k in (10, 11, 120):  # reads in between: only new samples are filled in each time
            recorder.history()
    for index in range(2):
        columns = recorder.arm_columns(index, fltve=index == 0)
        for row, (states, target) in enumerate(samples):
            ee = kin.link_points(states[index][:n])[-1]
            np.testing.assert_allclose(columns["actual"][row], ee[axes], rtol=0, atol=1e-12)
            np.testing.assert_allclose(columns["error"][row], np.linalg.norm(ee[axes] - target), rtol=0, atol=1e-12)
    if isinstance(kin, PlanarArm):
        qs = np.array([s[0][0][:n] for s in samples])
        np.testing.assert_allclose(end_effectors(kin, qs)[:, 2], 0.0)


def test_many_sessions_tick_every_two_tick_periods():
    assert tick_period(1) == TICK_S
    assert tick_period(MANY - 1) == TICK_S
    assert tick_period(MANY) == 2 * TICK_S
    assert tick_period(30) == 2 * TICK_S
    assert math.isclose(2 * TICK_S, 0.04)
