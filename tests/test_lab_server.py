"""The lab's viser server without a browser: controls exist with their ranges and drive the
engine, the scene follows the engine, the gizmo moves l_d(t), failures show in the page, and
the port is refused when busy and freed on stop."""

from __future__ import annotations

import asyncio
import math
import socket
import urllib.error
import urllib.request
from dataclasses import replace

import numpy as np
import pytest
from doubles import FAULT, FaultyKinematics, eventually
from viser import _messages

from fltve_lab.lab.app import serve
from fltve_lab.lab.gui import LAM_RANGE, PATH_LABELS, RUN_BUTTONS, SPEED_RANGE, WIDTH_RANGE_DEG
from fltve_lab.lab.plots import ALL_JOINTS
from fltve_lab.lab.server import PortInUseError
from fltve_lab.lab.settings import DT_CHOICES


@pytest.fixture
def lab(planar6):
    server = serve(planar6, port=0, block=False, shared=True, draw="server")
    yield server
    server.stop()


def test_serve_prints_the_url_and_binds_localhost(planar6, capsys):
    lab = serve(planar6, port=0, block=False, shared=True, draw="server")
    try:
        assert lab.url == f"http://127.0.0.1:{lab.port}/"
        assert lab.url in capsys.readouterr().out
        with urllib.request.urlopen(lab.url, timeout=5) as response:
            assert response.status == 200
            assert b"<html" in response.read().lower()
    finally:
        lab.stop()


def test_python_api_on_all_interfaces_gets_the_cli_policy(planar6, capsys):
    # serve(host="0.0.0.0") used to run open (no token); now it is the CLI's policy.
    lab = serve(planar6, host="0.0.0.0", port=0, block=False)
    try:
        token = lab.guard.token
        assert token is not None and lab.policy.token_generated
        assert lab.url == f"http://localhost:{lab.port}/?token={token}"
        out = capsys.readouterr().out
        assert "an access token was generated" in out and lab.url in out
        for url, status in ((f"http://127.0.0.1:{lab.port}/", 403), (f"http://127.0.0.1:{lab.port}/?token={token}", 200)):
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    assert response.status == status
            except urllib.error.HTTPError as error:
                assert error.code == status
    finally:
        lab.stop()


def test_gui_elements_exist_with_their_ranges(lab):
    gui = lab.gui
    assert (gui.lam.min, gui.lam.max, gui.lam.step, gui.lam.value) == (*LAM_RANGE, 10.0)
    assert (gui.width.min, gui.width.max, gui.width.step, gui.width.value) == (*WIDTH_RANGE_DEG, 15.0)
    assert (gui.speed.min, gui.speed.max, gui.speed.step, gui.speed.value) == (*SPEED_RANGE, 1.0)
    assert [float(v) for v in gui.dt.options] == list(DT_CHOICES) and gui.dt.value == "0.01"
    assert tuple(gui.path.options) == tuple(PATH_LABELS.values()) and gui.path.value == PATH_LABELS["paper"]
    assert tuple(gui.run_buttons.options) == RUN_BUTTONS == ("Play", "Pause", "Step", "Reset")
    assert gui.posture.value is True and gui.baseline.value is True
    assert gui.lam.label == "λ (1/s)" and gui.width.label == "Limit width ± (°)" and gui.dt.label == "ι (sampling gap, s)"
    assert "h = λι = 10 × 0.01 = 0.1" in gui.h_line.content
    plots = lab.plots
    assert plots.joint_selector.options[0] == ALL_JOINTS and len(plots.joint_selector.options) == 7
    assert len(plots.error.series) == 3 and len(plots.joint_sum.series) == 3
    assert len(plots.joints.series) == 1 + 2 + 2 * 6  # t, ±1 band, 6 joints × 2 algorithms


def test_controls_change_what_the_engine_runs(lab):
    engine = lab.engine
    lab.gui.lam.value = 4.0
    lab.gui.posture.value = False
    snapshot = engine.wait_for(lambda s: s.settings.lam == 4.0 and not s.settings.posture)
    assert snapshot.epoch == 1, "λ and the posture task apply without a restart"
    assert engine.runtime.arms[0].controller.gain == pytest.approx(0.04)
    assert engine.runtime.arms[0].controller.task is None
    lab.gui.dt.value = "0.001"
    snapshot = engine.wait_for(lambda s: s.epoch == 2)
    assert snapshot.settings.dt == 0.001 and snapshot.step == 0
    # "Keep h = λι" (on by default, the paper's way): λ = h/ι = 0.04/0.001
    assert snapshot.settings.lam == 40.0
    assert engine.runtime.arms[1].controller.gain == pytest.approx(0.04)
    lab.gui.keep_h.value = False
    lab.gui.dt.value = "0.01"
    snapshot = engine.wait_for(lambda s: s.settings.dt == 0.01)
    assert snapshot.settings.lam == 40.0 and engine.runtime.arms[1].controller.gain == pytest.approx(0.4)  # λ kept
    lab.gui.dt.value = "0.001"
    engine.wait_for(lambda s: s.settings.dt == 0.001)
    lab.gui.width.value = 20.0
    snapshot = engine.wait_for(lambda s: s.epoch == 5)
    np.testing.assert_allclose(snapshot.upper - snapshot.lower, 2 * math.radians(20.0), rtol=1e-12)
    lab.gui.speed.value = 2.0
    assert engine.wait_for(lambda s: s.settings.speed == 2.0).epoch == 5
    lab.gui.lam.value = 300.0  # h = 0.3: beyond both stable ranges, the page warns
    lab.engine.wait_for(lambda s: s.settings.lam == 300.0)
    assert eventually(lambda: "outside the stable range" in lab.gui.h_line.content)


def test_play_advances_the_engine_and_the_scene_follows(lab):
    fltve_arm = lab.scene.arms[0]
    frames = fltve_arm.frames
    before = [np.array(frame.wxyz) for frame in frames]
    lab.gui.run_buttons.value = "Play"
    snapshot = lab.engine.wait_for(lambda s: s.time > 1.0, timeout=10)
    assert snapshot.playing
    lab.gui.run_buttons.value = "Pause"
    paused = lab.engine.wait_for(lambda s: not s.playing)
    assert eventually(lambda: lab.gui.status.content.startswith(f"**t = {paused.time:.3f} s**"))
    after = [np.array(frame.wxyz) for frame in frames]
    assert max(np.abs(a - b).max() for a, b in zip(after, before)) > 1e-3, "the arm moved in the scene"
    np.testing.assert_allclose(lab.scene.target.position, paused.target_scene, atol=1e-6)
    trace = lab.scene.traces[0].points
    assert trace.shape[0] > 10 and trace.shape[1:] == (2, 3)
    np.testing.assert_allclose(trace[-1, 1], paused.history.arms[0].ee[-1], atol=1e-6)
    lab.gui.run_buttons.value = "Step"
    stepped = lab.engine.wait_for(lambda s: s.step == paused.step + 1)
    assert stepped.time == pytest.approx(paused.time + 0.01)
    lab.gui.run_buttons.value = "Reset"
    assert lab.engine.wait_for(lambda s: s.epoch == 2).step == 0


def _drag_gizmo(lab, position) -> None:
    """Deliver the message a browser sends while dragging the gizmo, through viser's handler."""
    message = _messages.TransformControlsUpdateMessage(
        name=lab.scene.gizmo.name, wxyz=(1.0, 0.0, 0.0, 0.0), position=tuple(float(v) for v in position)
    )
    handler = lab.server.scene._handle_transform_controls_updates
    asyncio.run_coroutine_threadsafe(handler(0, message), lab.server.get_event_loop()).result(timeout=5)


def test_dragging_the_gizmo_changes_the_desired_path(lab):
    lab.gui.path.value = PATH_LABELS["target"]
    start = lab.engine.wait_for(lambda s: s.settings.path == "target")
    assert eventually(lambda: lab.scene.gizmo.visible)
    goal = start.target_scene + np.array([-0.4, 0.25, 0.0])
    _drag_gizmo(lab, goal)
    assert eventually(lambda: np.allclose(lab.engine.runtime.path.position(0.0), goal[:2], atol=1e-12))
    lab.engine.step(400)
    snapshot = lab.engine.wait_for(lambda s: s.step == 400)
    np.testing.assert_allclose(snapshot.target, goal[:2], rtol=0, atol=1e-12)
    assert snapshot.arms[0].error < 1e-6, "FLTVE reached the dragged target"
    assert eventually(lambda: np.allclose(lab.scene.desired.points[-1, 1], goal, atol=1e-6))


def test_injected_failure_pauses_with_a_message_and_the_server_keeps_serving(planar6):
    kinematics = FaultyKinematics(planar6.kinematics)
    lab = serve(replace(planar6, kinematics=kinematics), port=0, block=False, shared=True, draw="server")
    try:
        lab.engine.step(20)
        lab.engine.wait_for(lambda s: s.step == 20)
        kinematics.mode = "raise"
        lab.gui.run_buttons.value = "Play"
        snapshot = lab.engine.wait_for(lambda s: all(arm.failure for arm in s.arms))
        assert f"RuntimeError: {FAULT}" in snapshot.arms[0].failure
        assert snapshot.step == 20 and not snapshot.playing
        assert eventually(lambda: lab.gui.alerts and "FLTVE (18) paused" in lab.gui.alert.content)
        assert "<b>failed</b>" in lab.gui.readouts.content  # the failed arm's state
        with urllib.request.urlopen(lab.url, timeout=5) as response:
            assert response.status == 200
        kinematics.armed = False
        lab.gui.run_buttons.value = "Reset"
        recovered = lab.engine.wait_for(lambda s: s.epoch == 2)
        assert [arm.failure for arm in recovered.arms] == [None, None]
        assert eventually(lambda: not lab.gui.alerts)
    finally:
        lab.stop()


def test_a_busy_port_is_refused_and_stop_frees_the_port(planar6):
    with socket.socket() as other:
        other.bind(("127.0.0.1", 0))
        other.listen()
        busy = other.getsockname()[1]
        with pytest.raises(PortInUseError, match=f"port {busy} on 127.0.0.1 is already in use"):
            serve(planar6, port=busy, block=False, shared=True, draw="server")
    lab = serve(planar6, port=busy, block=False, shared=True, draw="server")
    assert lab.port == busy
    lab.stop()
    assert not lab.engine.running
    with socket.socket() as again:
        again.bind(("127.0.0.1", busy))  # raises if the lab still held the port


def test_the_lab_server_is_hardened(lab):
    """serve() installs fltve_lab.lab.security: a DNS-rebinding Host gets 403, the share tunnel is off."""
    import http.client

    connection = http.client.HTTPConnection("127.0.0.1", lab.port, timeout=5)
    connection.request("GET", "/", headers={"Host": f"evil.example:{lab.port}"})
    response = connection.getresponse()
    assert response.status == 403 and b"only answers to localhost" in response.read()
    connection.close()
    assert lab.guard.refusals["host"] == 1
    assert lab.server.request_share_url() is None


def test_a_token_is_required_when_set(planar6):
    lab = serve(planar6, port=0, block=False, shared=True, draw="server", token="s3cret-token-123")
    try:
        assert lab.url.endswith("/?token=s3cret-token-123")
        with pytest.raises(urllib.error.HTTPError, match="403"):
            urllib.request.urlopen(lab.url.split("?")[0], timeout=5)
        with urllib.request.urlopen(lab.url, timeout=5) as response:
            assert response.status == 200
    finally:
        lab.stop()


# ------------------------------------------------------------------ beyond the paper (issue 6)


def test_beyond_the_paper_folder_starts_closed_with_its_controls(lab):
    from fltve_lab.lab.beyond import FORMULA_LABELS, LIMIT_LABELS, TASK_LABELS, lab_robot_choices

    beyond = lab.gui.beyond
    assert tuple(beyond.robot.options) == lab_robot_choices("planar6") and beyond.robot.value == "planar6"
    assert tuple(beyond.robot.options[:4]) == ("planar6", "planar3", "planar12", "arm7")
    assert tuple(beyond.task.options) == tuple(TASK_LABELS.values()) and beyond.task.value == TASK_LABELS["posture"]
    assert tuple(beyond.limits.options) == tuple(LIMIT_LABELS.values())
    assert tuple(beyond.formula.options) == tuple(FORMULA_LABELS.values())
    assert tuple(beyond.lock_joint.options) == ("1", "2", "3", "4", "5", "6") and not beyond.lock_joint.visible
    assert "A = [1 1 1 1 1 1], B = 0, d = 0" in beyond.task_line.content
    assert "stable for 0 < h < 0.2397" in beyond.formula_line.content
    folder = lab.server.gui._container_handle_from_uuid[beyond.robot._impl.parent_container_id]
    assert folder.label == "Beyond the paper" and folder.expand_by_default is False


def test_switching_robot_rebuilds_scene_plots_and_controls(lab):
    old_arm = lab.scene.arms[0]
    lab.gui.beyond.robot.value = "arm7"
    snapshot = lab.engine.wait_for(lambda s: s.robot.name == "arm7", timeout=60)
    assert snapshot.settings.width_deg == 30.0 and snapshot.step == 0
    assert eventually(lambda: lab.scene.arms[0] is not old_arm, timeout=10)
    assert old_arm.root._impl.removed, "the planar arm left the scene"
    assert lab.gui.width.value == 30.0
    assert eventually(lambda: len(lab.plots.joints.series) == 1 + 2 + 2 * 7)
    assert len(lab.plots.joint_selector.options) == 8
    assert eventually(lambda: lab.plots.joint_sum.title == "Σq (layer-4 quantity)")
    assert eventually(lambda: len(lab.gui.beyond.lock_joint.options) == 7)
    assert len(lab.plots.slack.chart.series) == 1 + 1 + 7 + 1
    lab.engine.step(100)
    stepped = lab.engine.wait_for(lambda s: s.step == 100, timeout=30)
    assert stepped.arms[0].failure is None and stepped.arms[0].error < 1e-5  # still converging at t = 1 s
    assert eventually(lambda: not np.allclose(lab.scene.arms[0].frames[1].wxyz,
                                               old_arm.frames[1].wxyz))


def test_task_preset_from_the_page_applies_at_once(lab):
    from fltve_lab.lab.beyond import TASK_LABELS
    from fltve_lab.model.tasks import LockJointTask

    lab.engine.step(50)
    lab.engine.wait_for(lambda s: s.step == 50)
    beyond = lab.gui.beyond
    beyond.task.value = TASK_LABELS["lock"]
    beyond.lock_joint.value = "2"
    snapshot = lab.engine.wait_for(lambda s: s.task.name == "lock:2")
    assert snapshot.epoch == 1 and lab.engine.runtime.fltve.task == LockJointTask(1)
    assert eventually(lambda: "A = [0 1 0 0 0 0]" in beyond.task_line.content)
    assert eventually(lambda: lab.gui.posture.value is False and beyond.lock_joint.visible)
    assert eventually(lambda: lab.plots.joint_sum.title == "q2 (layer-4 task lock:2: held constant)")
    lab.gui.posture.value = True  # the paper's checkbox brings the posture task back
    assert lab.engine.wait_for(lambda s: s.task.name == "posture").epoch == 1


def test_limits_formula_and_noise_from_the_page(lab):
    from fltve_lab.formulas import EULER
    from fltve_lab.lab.beyond import FORMULA_LABELS, LIMIT_LABELS

    beyond = lab.gui.beyond
    beyond.limits.value = LIMIT_LABELS["oscillating"]
    assert lab.engine.wait_for(lambda s: s.settings.limits == "oscillating").epoch == 2
    beyond.formula.value = FORMULA_LABELS["euler"]
    assert lab.engine.wait_for(lambda s: s.settings.formula == "euler").epoch == 3
    assert lab.engine.runtime.fltve.formula is EULER
    assert eventually(lambda: "Euler forward: order 1, stable for 0 < h < 2.0000" in beyond.formula_line.content)
    beyond.noise["joint_noise_std"].value = 1e-4
    beyond.noise["seed"].value = 5
    snapshot = lab.engine.wait_for(lambda s: s.settings.seed == 5 and s.settings.joint_noise_std == 1e-4)
    assert snapshot.epoch == 3, "noise applies at once"
    lab.engine.step(1)
    lab.engine.wait_for(lambda s: s.step == 1)
    disturbance = lab.engine.runtime.fltve.disturbance
    assert (disturbance.joint_noise_std, disturbance.seed) == (1e-4, 5)
    lab.engine.step(500)
    snapshot = lab.engine.wait_for(lambda s: s.step == 501, timeout=30)
    t = snapshot.history.time
    np.testing.assert_allclose(snapshot.history.upper[:, 0] - snapshot.history.lower[:, 0], 2 * math.radians(15.0), rtol=1e-12)
    centre = lab.engine.robot.q0[0] + math.radians(5.0) * np.sin(2 * np.pi * t / 20.0)  # centre ± w/3, P = 20 s
    np.testing.assert_allclose(0.5 * (snapshot.history.upper[:, 0] + snapshot.history.lower[:, 0]), centre, atol=1e-12)


def _table_numbers(content: str) -> np.ndarray:
    """The numbers of the slack table's joint rows (q − q⁻, θ², q⁺ − q, γ² in degrees)."""
    import re

    rows = [line for line in content.splitlines() if line.startswith("| q")]
    return np.array([[float(v) for v in re.findall(r"-?\d+\.\d+", row)] for row in rows])


def test_slack_readout_shows_the_margins_of_the_snapshot(lab):
    lab.engine.step(700)
    snapshot = lab.engine.wait_for(lambda s: s.step == 700, timeout=30)
    assert eventually(lambda: "q − q⁻ (°)" in lab.plots.slack.table.content
                       and f"{math.degrees(snapshot.upper[0] - snapshot.arms[0].q[0]):.2f}" in lab.plots.slack.table.content)
    numbers = _table_numbers(lab.plots.slack.table.content)
    fltve = snapshot.arms[0]
    np.testing.assert_allclose(numbers[:, 2], np.degrees(snapshot.upper - fltve.q), rtol=0, atol=0.006)
    np.testing.assert_allclose(numbers[:, 0], np.degrees(fltve.q - snapshot.lower), rtol=0, atol=0.006)
    # Layers 2 and 3 have converged: γ² = q⁺ − q and θ² = q − q⁻.
    np.testing.assert_allclose(numbers[:, 3], numbers[:, 2], rtol=0, atol=0.011)
    np.testing.assert_allclose(numbers[:, 1], numbers[:, 0], rtol=0, atol=0.011)
    data = lab.plots.slack.chart.data
    np.testing.assert_allclose(data[2][-1], np.degrees(min(snapshot.upper[0] - snapshot.history.arms[0].q[-1, 0],
                                                          snapshot.history.arms[0].q[-1, 0] - snapshot.lower[0])), atol=1e-9)


def test_a_far_drag_is_clamped_to_the_reach(lab):
    from fltve_lab.lab.snapshot import REACH_FRACTION

    # Through the engine, not a server-side write to the dropdown: that write's callback runs
    # in viser's pool and can race the display putting the control back (seen under load).
    lab.engine.update(path="target")
    lab.engine.wait_for(lambda s: s.settings.path == "target")
    assert eventually(lambda: lab.scene.gizmo.visible and lab.scene.reach.visible)
    _drag_gizmo(lab, (30.0, 40.0, 0.0))
    clamped = REACH_FRACTION * 6.0 * np.array([0.6, 0.8])
    # viser runs the gizmo's callback in its thread pool: step only once the engine has the target.
    assert eventually(lambda: np.allclose(lab.engine.runtime.path.position(0.0), clamped, rtol=1e-12))
    lab.engine.step(5)
    snapshot = lab.engine.wait_for(lambda s: s.step == 5)
    assert np.linalg.norm(snapshot.target - snapshot.robot.base[:2]) <= REACH_FRACTION * snapshot.robot.reach * (1 + 1e-12)
    np.testing.assert_allclose(snapshot.target, clamped, rtol=1e-12)
    assert snapshot.target_clamped
    assert eventually(lambda: "target held at 0.98 × reach" in lab.gui.status.content)
