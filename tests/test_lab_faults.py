"""Fault injection through the running lab (issue 5): the engine thread and the server survive.

Every case checks the same contract at the lab level, on top of the core's own
(tests/test_fault_injection.py): the faulty controller pauses (or the run degrades) with the
reason in the published snapshot and in the page, the engine thread stays alive, the server
keeps serving (a connected websocket client still receives messages, a new one connects,
``server.get_clients()`` answers, the page loads), and Reset brings q(t₀) back and stepping
resumes. Faults come from wrapper kinematics objects, never from patching numpy.

Cases: an exception inside a step, NaN from the kinematics, a singular Jacobian (straight arm,
q(t₀) = 0), the gizmo dragged far outside the workspace, the limit width at the slider's
minimum (and 0, which is refused), λ beyond the stable range. All traffic goes to 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import math
import re
import threading
import time
import urllib.request
from dataclasses import replace

import msgspec
import numpy as np
import pytest
from doubles import FAULT, FaultyKinematics, eventually
from test_lab_server import _drag_gizmo  # the message a browser sends while dragging
from test_security import SUBPROTOCOL, open_ws
from viser import _messages
from websockets.asyncio.client import connect

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.app import serve
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import LAM_RANGE, PATH_LABELS, WIDTH_RANGE_DEG
from fltve_lab.lab.server import LabServer
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.snapshot import LabSnapshot

NON_FINITE = "kinematics returned a non-finite f(q) or J(q) (NaN or inf)"


def settled(engine: LabEngine, steps: int, timeout: float = 30.0) -> LabSnapshot:
    """The snapshot once the clock reached ``steps`` or every controller is paused."""
    return engine.wait_for(lambda s: s.step >= steps or all(arm.failure for arm in s.arms), timeout)


def assert_reset_recovers(engine: LabEngine, q0, steps: int = 20) -> LabSnapshot:
    """Reset: failures cleared, q(t₀) back exactly, and ``steps`` steps run again."""
    assert engine.running, "the engine thread survived the fault"
    epoch = engine.latest.epoch
    engine.reset()
    snapshot = engine.wait_for(lambda s: s.epoch == epoch + 1)
    assert [arm.failure for arm in snapshot.arms] == [None, None]
    assert snapshot.step == 0 and snapshot.message is None
    for arm in snapshot.arms:
        np.testing.assert_allclose(arm.q, q0, rtol=0, atol=0)
    engine.step(steps)
    snapshot = engine.wait_for(lambda s: s.step == steps)
    assert [arm.steps for arm in snapshot.arms] == [steps, steps]
    assert [arm.failure for arm in snapshot.arms] == [None, None]
    assert all(np.all(np.isfinite(arm.state)) for arm in snapshot.arms)
    return snapshot


# --- engine level ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("mode", "reason"),
    # A fault that is not numerical is not called a divergence: the arm pauses with the exception.
    [
        ("raise", f"RuntimeError: {FAULT}"),
        ("nan position", f"diverged at step 10 (t = 0.1 s): {NON_FINITE}"),
        ("nan jacobian", f"diverged at step 10 (t = 0.1 s): {NON_FINITE}"),
    ],
)
def test_kinematics_fault_pauses_both_with_the_reason_and_reset_recovers(make_engine, planar6, mode, reason):
    kinematics = FaultyKinematics(planar6.kinematics)
    engine = make_engine(replace(planar6, kinematics=kinematics), dt=0.01)
    engine.step(10)
    good = engine.wait_for(lambda s: s.step == 10)
    kinematics.mode = mode
    engine.play()
    snapshot = engine.wait_for(lambda s: all(arm.failure for arm in s.arms) and not s.playing)
    assert [arm.failure for arm in snapshot.arms] == [
        f"FLTVE (18) paused: {reason}",
        f"conventional (19) paused: {reason}",
    ]
    # Both paused: the clock stopped at the last good step and each keeps its last good state.
    assert snapshot.step == 10 and not engine.settings.playing
    for arm, before in zip(snapshot.arms, good.arms):
        np.testing.assert_array_equal(arm.state, before.state)
    kinematics.mode = None
    assert_reset_recovers(engine, planar6.q0)


def test_singular_jacobian_of_a_straight_arm_pauses_and_reset_replays_it_exactly(make_engine, planar6):
    straight = replace(planar6, q0=(0.0,) * 6)  # stretched along x: J has rank 1
    engine = make_engine(straight, dt=0.01)
    engine.step(100)
    first = settled(engine, 100)
    pattern = (r"^{label} paused: diverged at step 2 \(t = 0.02 s\): the state jumped by more than 3.142 in one "
               r"step \(exploding oscillation\); the target is 0.00471 m from the end effector and σ_min\(J\) = ")
    for arm, label in zip(first.arms, (r"FLTVE \(18\)", r"conventional \(19\)")):
        assert arm.failure is not None
        assert re.match(pattern.format(label=label), arm.failure), arm.failure
        assert np.all(np.isfinite(arm.state))
    assert first.step == 2
    # Reset is a true restart: the same two good steps, then the same failure, word for word.
    assert_reset_recovers(engine, straight.q0, steps=2)
    engine.step(100)
    again = settled(engine, 102)
    assert [arm.failure for arm in again.arms] == [arm.failure for arm in first.arms]


def test_target_dragged_far_outside_is_clamped_then_fltve_pauses_alone(make_engine, planar6):
    engine = make_engine(planar6, dt=0.01, path="target")
    start = engine.latest.target.copy()
    placed = engine.set_target(np.array([100.0, 100.0, 0.0]))  # the arm reaches 6 m
    assert placed is not None
    base = planar6.kinematics.link_points(np.array(planar6.q0))[0]
    np.testing.assert_allclose(np.linalg.norm(placed[:2] - base[:2]), 0.98 * 6.0, rtol=1e-12)
    np.testing.assert_allclose(placed[0] - base[0], placed[1] - base[1], rtol=1e-12)  # along (1, 1)
    engine.step(400)
    snapshot = engine.wait_for(lambda s: s.step == 400, timeout=30)
    fltve, conventional = snapshot.arms
    assert fltve.failure is not None and fltve.failure.startswith("FLTVE (18) paused: diverged at step ")
    assert "the dragged target is kept within 0.98 × reach" in fltve.failure
    # The baseline has no limits to respect: it reaches the clamped target and keeps running.
    assert conventional.failure is None and conventional.steps == 400 and conventional.error < 1e-6
    recovered = assert_reset_recovers(engine, planar6.q0)
    np.testing.assert_allclose(recovered.target, start, rtol=0, atol=1e-12)  # the target is home again


def test_limit_width_at_the_slider_minimum_degrades_without_pausing(make_engine, planar6):
    width = WIDTH_RANGE_DEG[0]
    assert width == 1.0
    engine = make_engine(planar6, dt=0.01, width_deg=width)
    engine.step(3000)  # 30 s of the paper's path
    snapshot = engine.wait_for(lambda s: s.step == 3000, timeout=60)
    fltve, conventional = snapshot.arms
    assert fltve.failure is None and conventional.failure is None
    assert all(np.all(np.isfinite(arm.state)) for arm in snapshot.arms)
    np.testing.assert_allclose(snapshot.upper - snapshot.lower, 2 * math.radians(width), rtol=1e-12)
    # Degraded, not broken: a 1° band cannot hold the paper's path with the posture task, so
    # FLTVE leaves it (the readouts say "out") while it still tracks to under a millimetre ...
    assert fltve.max_violation > math.radians(width)
    assert fltve.error < 1e-3
    # ... and layer 4 still holds the joint sum.
    assert fltve.max_drift < 1e-9
    assert_reset_recovers(engine, planar6.q0)


def test_limit_width_zero_is_refused_and_changes_nothing(make_engine):
    engine = make_engine(dt=0.01)
    with pytest.raises(ConfigurationError) as info:
        engine.update(width_deg=0.0)
    assert str(info.value) == "limit width (degrees) must be in (0, 180], got 0.0"
    assert engine.settings.width_deg == 15.0
    engine.step(5)
    assert engine.wait_for(lambda s: s.step == 5).epoch == 1


def test_lambda_beyond_the_stable_range_pauses_both_and_reset_recovers(make_engine, planar6):
    engine = make_engine(planar6, dt=0.01, playing=True)
    engine.update(lam=LAM_RANGE[1])  # the slider's maximum: h = 300 × 0.01 = 3
    snapshot = engine.wait_for(lambda s: all(arm.failure for arm in s.arms) and not s.playing, timeout=30)
    fltve, conventional = snapshot.arms
    assert "h = 3 is outside the stable range (0, 0.2397) of paper's formula (11) / algorithm (18)" in fltve.failure
    assert "h = 3 is outside the stable range (0, 0.2808) of conventional formula of algorithm (19)" in conventional.failure
    assert engine.running
    engine.update(lam=10.0)
    assert_reset_recovers(engine, planar6.q0)


# --- through the server ---------------------------------------------------------------------


CAMERA = _messages.ViewerCameraMessage(
    wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 10.0), fov=1.0, near=0.01, far=100.0,
    image_height=600, image_width=800, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 0.0, 1.0),
)


class WebsocketClient:
    """A viser client on 127.0.0.1 in its own thread, counting the messages it receives.

    It sends one camera message, as a browser does, so the server registers it.
    """

    def __init__(self, server):
        self.port = server.get_port()
        self.received = 0
        self.error: BaseException | None = None
        self.opened = threading.Event()
        self.stopping = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self.main()), daemon=True)
        self.thread.start()
        assert self.opened.wait(10), f"websocket client did not connect: {self.error!r}"
        assert self.error is None, self.error
        registered = eventually(lambda: len(server.get_clients()) == 1)
        assert registered, f"the server did not register the client: {server.get_clients()}"
        self.client_id = next(iter(server.get_clients()))

    async def main(self) -> None:
        try:
            async with connect(f"ws://127.0.0.1:{self.port}/", subprotocols=[SUBPROTOCOL], open_timeout=5) as ws:
                # viser counts a client as connected (get_clients) from its first camera message.
                await ws.send(msgspec.msgpack.encode(CAMERA.as_serializable_dict()))
                self.opened.set()
                while not self.stopping.is_set():
                    try:
                        await asyncio.wait_for(ws.recv(), timeout=0.2)
                    except TimeoutError:
                        continue
                    self.received += 1
        except BaseException as error:  # reported by the test, never swallowed silently
            self.error = error
            self.opened.set()

    def close(self) -> None:
        self.stopping.set()
        self.thread.join(5)


def assert_still_serving(lab: LabServer, client: WebsocketClient) -> None:
    """The page loads, a new websocket connects, the old one is still connected and fed."""
    with urllib.request.urlopen(lab.url, timeout=5) as response:
        assert response.status == 200
    assert open_ws(f"ws://127.0.0.1:{lab.port}/") == "bytes"
    assert client.error is None
    assert list(lab.server.get_clients()) == [client.client_id]
    before = client.received
    lab.gui.speed.value = 1.5  # any change makes the display thread push to every client
    assert eventually(lambda: client.received > before), "the connected client got nothing after the fault"


def page_alert(lab: LabServer) -> str:
    return lab.gui.alert.content if lab.gui.alerts else ""


def reset_through_the_page(lab: LabServer, q0) -> None:
    epoch = lab.engine.latest.epoch
    lab.gui.run_buttons.value = "Reset"
    snapshot = lab.engine.wait_for(lambda s: s.epoch == epoch + 1)
    assert [arm.failure for arm in snapshot.arms] == [None, None]
    np.testing.assert_allclose(snapshot.arms[0].q, q0, rtol=0, atol=0)
    assert eventually(lambda: not lab.gui.alerts), lab.gui.alert.content
    lab.gui.run_buttons.value = "Step"
    assert lab.engine.wait_for(lambda s: s.step == 1).arms[0].steps == 1


@pytest.fixture
def faulty_lab(planar6):
    kinematics = FaultyKinematics(planar6.kinematics)
    lab = serve(replace(planar6, kinematics=kinematics), port=0, block=False, shared=True, draw="server")
    client = WebsocketClient(lab.server)
    yield lab, kinematics, client
    client.close()
    lab.stop()
    assert not lab.engine.running


def test_page_shows_an_exception_in_a_step_and_keeps_serving(faulty_lab, planar6):
    lab, kinematics, client = faulty_lab
    lab.engine.step(10)
    lab.engine.wait_for(lambda s: s.step == 10)
    kinematics.mode = "raise"
    lab.gui.run_buttons.value = "Play"
    snapshot = lab.engine.wait_for(lambda s: all(arm.failure for arm in s.arms) and not s.playing)
    expected = f"FLTVE (18) paused: RuntimeError: {FAULT}"
    assert snapshot.arms[0].failure == expected
    assert eventually(lambda: expected in page_alert(lab)), lab.gui.alert.content
    assert eventually(lambda: "<b>failed</b>" in lab.gui.readouts.content)
    assert lab.engine.running
    assert_still_serving(lab, client)
    kinematics.mode = None
    reset_through_the_page(lab, planar6.q0)


def test_page_shows_a_gizmo_dragged_out_of_reach_and_keeps_serving(faulty_lab, planar6):
    lab, _, client = faulty_lab
    lab.gui.path.value = PATH_LABELS["target"]
    start = lab.engine.wait_for(lambda s: s.settings.path == "target")
    _drag_gizmo(lab, np.array([100.0, 100.0, 0.0]))  # the arm reaches 6 m
    # The scene hands the drag to the engine from viser's callback pool: wait until it landed,
    # or the target would jump mid-run (a different fault: an infinite l̇_d).
    assert eventually(lambda: not np.allclose(lab.engine.runtime.path.position(0.0), start.target))
    np.testing.assert_allclose(lab.engine.runtime.path.position(0.0), [0.98 * 6 / np.sqrt(2)] * 2, rtol=1e-12)
    lab.engine.step(400)
    snapshot = lab.engine.wait_for(lambda s: s.step == 400, timeout=30)
    assert snapshot.arms[0].failure is not None and snapshot.arms[1].failure is None
    assert eventually(lambda: "FLTVE (18) paused: diverged at step" in page_alert(lab)), lab.gui.alert.content
    assert "the dragged target is kept within 0.98 × reach" in page_alert(lab)
    assert_still_serving(lab, client)
    reset_through_the_page(lab, planar6.q0)


def test_page_shows_lambda_beyond_the_stable_range_and_keeps_serving(faulty_lab, planar6):
    lab, _, client = faulty_lab
    lab.gui.lam.value = LAM_RANGE[1]
    assert eventually(lambda: "outside the stable range" in lab.gui.h_line.content)
    lab.gui.run_buttons.value = "Play"
    lab.engine.wait_for(lambda s: all(arm.failure for arm in s.arms) and not s.playing, timeout=30)
    assert eventually(lambda: "h = 3 is outside the stable range (0, 0.2397)" in page_alert(lab)), lab.gui.alert.content
    assert_still_serving(lab, client)
    lab.gui.lam.value = 10.0
    lab.engine.wait_for(lambda s: s.settings.lam == 10.0)
    reset_through_the_page(lab, planar6.q0)


def test_page_shows_a_refused_width_of_zero(faulty_lab):
    lab, _, client = faulty_lab
    assert lab.gui.submit(width_deg=0.0) is False  # what the width callback runs
    assert eventually(lambda: "limit width (degrees) must be in (0, 180], got 0.0" in page_alert(lab)), lab.gui.alert.content
    assert lab.engine.settings.width_deg == 15.0 and lab.engine.latest.epoch == 1
    assert_still_serving(lab, client)


def test_display_thread_survives_an_exception_while_pushing_a_frame(faulty_lab):
    # Seen in the soak: viser's message buffer raised "RuntimeError: deque mutated during
    # iteration" inside scene.update, the display thread died and the page froze for good.
    lab, _, client = faulty_lab
    original = lab.scene.update
    raised = threading.Event()

    def update_once_failing(snapshot, **options):
        if not raised.is_set():
            raised.set()
            raise RuntimeError("deque mutated during iteration")
        return original(snapshot, **options)

    lab.scene.update = update_once_failing  # instance attribute: this lab's scene only
    lab.engine.step(5)
    lab.engine.wait_for(lambda s: s.step == 5)
    assert raised.wait(10)
    # raised is set just before the exception leaves update(): wait for the loop to count it.
    assert eventually(lambda: lab.display_errors == 1)
    assert lab.last_display_error == "RuntimeError: deque mutated during iteration"
    assert lab.display_running, "the display thread died"
    # The skipped frame is pushed again: the page shows step 5 after all.
    assert eventually(lambda: "step k = 5" in lab.gui.status.content), lab.gui.status.content
    assert_still_serving(lab, client)


# --- the engine thread survives anything, including its own error path (issue 10) ----------


def test_a_restart_that_fails_unexpectedly_is_tried_once_and_the_engine_survives(planar6, fake_clock, monkeypatch):
    # The hostile trial: a restart that raised MemoryError (ι = 1e-12) was retried every tick
    # at full CPU; then robot = planar12 failed after the robot had been swapped in, so the
    # error handler's own _publish() raised and the engine thread died for good.
    import fltve_lab.lab.recorder as recorder_module

    engine = LabEngine(planar6, LabSettings(dt=0.01), clock=fake_clock)  # ticked here, then by its thread
    real_ring, failing, attempts = recorder_module.RingBuffer, [True], [0]

    def ring(capacity: int, width: int):  # every restart allocates its history first
        if failing[0]:
            attempts[0] += 1
            raise MemoryError("injected: no memory for the history")
        return real_ring(capacity, width)

    monkeypatch.setattr(recorder_module, "RingBuffer", ring)
    engine.update(dt=0.001)
    assert engine.tick() is None, "the refusal is published and the engine sleeps: no retry"
    snapshot = engine.latest
    assert snapshot.message == "not applied: MemoryError: injected: no memory for the history"
    assert snapshot.settings.dt == 0.01 and engine.settings.dt == 0.01  # the request is withdrawn
    engine.update(robot="planar12")
    engine.tick()
    snapshot = engine.latest
    assert snapshot.robot.name == "planar6" and snapshot.robot.n == 6  # nothing half-replaced
    assert snapshot.message is not None
    for _ in range(100):  # a retry loop would restart at every one of these ticks
        fake_clock.advance(0.02)
        assert engine.tick() is None
    assert attempts[0] == 2, "each refused restart was tried once"
    failing[0] = False
    engine.start()
    try:
        assert_reset_recovers(engine, planar6.q0)
        engine.update(robot="planar12")  # a sound request still applies afterwards
        assert engine.wait_for(lambda s: s.robot.n == 12).settings.robot == "planar12"
    finally:
        engine.stop()


def test_the_trials_tiny_sampling_gap_no_longer_asks_for_terabytes(make_engine, planar6):
    # ι = 1e-12 sized the fold buffer at 8e10 rows (3.5 TiB); it is capped, so the restart
    # applies (the dropdown refuses the value anyway) and the lab keeps stepping.
    engine = make_engine(planar6, dt=0.01)
    engine.update(dt=1e-12)
    snapshot = engine.wait_for(lambda s: s.epoch == 2)
    assert snapshot.message is None and snapshot.settings.dt == 1e-12
    assert max(arm.batch.shape[0] for arm in engine.runtime.arms) == engine_module_max_batch()
    engine.update(robot="planar12")
    assert engine.wait_for(lambda s: s.robot.n == 12).epoch == 3
    engine.step(3)
    assert engine.wait_for(lambda s: s.step == 3).arms[0].failure is None
    assert engine.running


def engine_module_max_batch() -> int:
    from fltve_lab.lab.runtime import MAX_BATCH

    return MAX_BATCH


def test_an_exception_in_the_engines_error_path_does_not_kill_it(make_engine, planar6):
    engine = make_engine(planar6, dt=0.01)
    run = engine.runtime  # what the engine steps and publishes: the faults go in there
    advance, snapshot = run.advance, run.snapshot
    failures = {"tick": 1, "publish": 1}  # a tick fails, then so does its error path

    def failing_advance(*args):
        if failures["tick"]:
            failures["tick"] -= 1
            raise RuntimeError("injected fault in a tick")
        return advance(*args)

    def failing_snapshot(*args, **fields):
        if failures["publish"] and not failures["tick"]:  # the first publish after the fault: the error path's
            failures["publish"] -= 1
            raise RuntimeError("injected fault in the error path")
        return snapshot(*args, **fields)

    run.advance, run.snapshot = failing_advance, failing_snapshot
    engine.play()
    assert eventually(lambda: failures == {"tick": 0, "publish": 0})
    assert engine.running
    snapshot = engine.wait_for(lambda s: s.message is not None)
    assert snapshot.message == ("engine error, paused: RuntimeError: injected fault in a tick; "
                                "then RuntimeError while reporting it")
    assert not engine.settings.playing  # paused: nothing is retried
    assert_reset_recovers(engine, planar6.q0)
    engine.play()
    assert engine.wait_for(lambda s: s.step > 50).playing
