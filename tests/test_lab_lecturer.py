"""Issue 15 without a browser: chart windows, presets that keep FLTVE in its band (re-run with
the core), the band-exit explanation, h kept across ι, client values never lost (injected
clock), and the CSV settings line of a lab recording."""

from __future__ import annotations

import io
import json
import math
import time
import zipfile

import numpy as np
import pytest
import viser
from doubles import deliver

from fltve_lab.lab.advice import PRESETS, band_exit_advice, keep_h_lam
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import LAM_RANGE
from fltve_lab.lab.inputs import SETTLE_S, ClientInputs, on_client_update, show_in_force
from fltve_lab.lab.plots import StripChart, x_window
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.snapshot import export_zip
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate


def test_the_x_window_always_covers_the_data_and_moves_by_whole_steps():
    rng = np.random.default_rng(4)
    for _ in range(500):
        first = float(rng.uniform(-5, 500))
        last = first + float(rng.uniform(0, 70))
        lo, hi = x_window(first, last)
        assert lo <= first and last <= hi and hi > lo
        assert hi - lo <= (last - first) * 1.5 + 2.0  # never a window far wider than the data
    assert x_window(52.3, 112.3) == (50.0, 120.0)
    assert x_window(0.0, 0.0) == (0.0, 1.0)
    assert x_window(0.0, 3.7) == (0.0, 4.0)


def test_a_strip_chart_changes_its_window_only_when_the_data_crosses_a_step(server):
    t = np.linspace(0.0, 10.0, 11)
    chart = StripChart(server.gui, (t, t), ({"label": "t"}, {"label": "y"}), title="c")
    assert chart.handle.scales == {"x": {"time": False, "range": [0.0, 10.0]}}
    assigned, previous = [], chart.handle.scales
    expected, shown = [], (0.0, 10.0)
    for end in np.arange(10.0, 40.0, 0.04):  # 25 pushes a simulated second
        t = np.linspace(end - 10.0, end, 11)
        chart.push((t, t))
        if chart.handle.scales is not previous:  # a new prop: viser rebuilds the chart
            previous = chart.handle.scales
            assigned.append(previous)
        lo, hi = chart.handle.scales["x"]["range"]
        assert lo <= t[0] and t[-1] <= hi
        if x_window(t[0], t[-1]) != shown:
            shown = x_window(t[0], t[-1])
            expected.append({"x": {"time": False, "range": [shown[0], shown[1]]}})
    assert assigned == expected and 25 <= len(assigned) <= 31  # once a simulated second, not 750 times


def test_every_preset_keeps_fltve_inside_its_band_for_120_s(planar6):
    for label, preset in PRESETS.items():
        config = RunConfig(algorithm="fltve", dt=0.01, gain=0.1, width_deg=preset.width_deg, posture=preset.posture,
                           path=preset.path, duration=120.0)
        result = simulate(config, robot=planar6)
        margin = math.degrees(result.metrics.max_limit_violation)
        assert margin < 0.0, f"{label}: FLTVE left its band by {margin:.4f}°"
        np.testing.assert_allclose(margin, preset.margin_deg, atol=0.01)


def test_leaving_the_band_is_explained_with_what_would_help(planar6):
    engine = LabEngine(planar6, LabSettings(path="circle")).start()
    engine.step(2500)  # 25 s of the circle at ±15° with the posture task
    snapshot = engine.wait_for(lambda s: s.step == 2500, timeout=60)
    engine.stop()
    assert snapshot.arms[0].max_violation > math.radians(1.0)
    text = band_exit_advice(snapshot, snapshot.settings)
    assert text.startswith("**FLTVE left its ±15° band** (by up to ")
    out = float(text.split("by up to ")[1].split("°")[0])
    np.testing.assert_allclose(out, math.degrees(snapshot.arms[0].max_violation), atol=0.005)
    assert "the path plus the posture task cannot be met inside this band" in text
    assert "a wider band (Limit width > 15°), or the posture task off" in text
    assert "“circle: ±45°, posture on” or “circle: ±20°, posture off”" in text

    inside = LabEngine(planar6, LabSettings()).start()  # the paper's experiment
    inside.step(500)
    snapshot = inside.wait_for(lambda s: s.step == 500, timeout=60)
    inside.stop()
    assert band_exit_advice(snapshot, snapshot.settings) is None


def test_a_new_iota_keeps_h_on_the_lam_grid():
    assert keep_h_lam(0.1, 0.1, LAM_RANGE) == (1.0, False)
    assert keep_h_lam(0.1, 0.001, LAM_RANGE) == (100.0, False)
    assert keep_h_lam(0.125, 0.02, LAM_RANGE) == (6.5, True)  # 6.25 is off the 0.5 grid
    assert keep_h_lam(0.5, 0.001, LAM_RANGE) == (300.0, True)  # 500 is beyond the slider


class _Client:
    client_id = 7


def test_a_callback_submits_the_clients_value_even_if_the_display_reset_the_control(server):
    inputs = ClientInputs(server).install()
    checkbox = server.gui.add_checkbox("posture", True)
    server.get_clients = lambda: {7: _Client()}
    inputs.watch(checkbox)
    mark = inputs.mark()  # the display reads the engine's settings (posture on) ...
    deliver(server, inputs, checkbox, 7, False)  # ... a client unticks ...
    show_in_force(inputs, checkbox, True, mark)  # ... and the display's frame, read before, comes in
    assert checkbox.value is False, "the display put the older value back"
    checkbox.value = True  # even if something did reset the handle,
    assert inputs.accepted(checkbox) is False  # the callback gets what the client sent
    inputs.settled(checkbox)
    show_in_force(inputs, checkbox, False, inputs.mark())  # a frame read after the change applies
    assert checkbox.value is False


def test_a_slider_applies_once_still_with_its_last_value(server):
    now = [0.0]
    inputs = ClientInputs(server, clock=lambda: now[0]).install()
    slider = server.gui.add_slider("λ", 0.5, 300.0, 0.5, 10.0)
    server.get_clients = lambda: {7: _Client()}
    inputs.watch(slider)
    applied = []
    for value in (20.0, 40.0, 60.0, 100.0):  # a drag: each value's callback asks to settle
        deliver(server, inputs, slider, 7, value)
        inputs.settle(slider, lambda: applied.append(inputs.accepted(slider)))
        inputs.settled(slider)
        now[0] += 0.05
    time.sleep(0.2)  # the settle thread has looked several times: the clock says not yet
    assert applied == [] and inputs.in_flight(slider)
    now[0] += SETTLE_S
    deadline = time.monotonic() + 10.0
    while inputs.in_flight(slider) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert applied == [100.0] and not inputs.in_flight(slider)


def test_the_csv_settings_line_describes_the_lab_run(planar6):
    engine = LabEngine(planar6, LabSettings(dt=0.01)).start()
    engine.step(250)
    engine.wait_for(lambda s: s.step == 250, timeout=60)
    run = engine.request_export().result(timeout=10)
    engine.stop()
    archive = zipfile.ZipFile(io.BytesIO(export_zip(run)))
    first = archive.read("fltve.csv").decode().splitlines()[0]
    settings = json.loads(first.removeprefix("# settings: "))
    np.testing.assert_allclose(settings["settings"]["duration"], 2.5, rtol=1e-12)
    assert settings["step_us"] is None and settings["wall_s"] is None


@pytest.mark.parametrize("aspect", [0.4375, 0.912, 1.6, None])
@pytest.mark.parametrize("planar", [True, False])
def test_the_camera_fits_every_point_inside_the_view_with_its_margin(aspect, planar):
    """camera_pose backs off just enough: every point projects within 1/1.1 of the half-view
    (a pinhole with the vertical fov and the canvas' aspect), and one point is on that margin."""
    from fltve_lab.lab.layout import camera_pose

    rng = np.random.default_rng(7)
    points = rng.uniform(-3, 3, size=(40, 3)) + [5.0, 2.0, 0.0]
    if planar:
        points[:, 2] = 0.0
    fov = math.radians(50.0)
    position, look_at, up = camera_pose(points, planar, fov, aspect)
    forward = (look_at - position) / np.linalg.norm(look_at - position)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    screen_up = np.cross(right, forward)
    seen = np.vstack([points, np.zeros(3)]) - position
    depth = seen @ forward
    tan_v = math.tan(0.5 * fov)
    x = (seen @ right) / (depth * tan_v * (aspect or 0.6))
    y = (seen @ screen_up) / (depth * tan_v)
    extent = max(np.abs(x).max(), np.abs(y).max())
    np.testing.assert_allclose(extent, 1 / 1.1, rtol=1e-9)
    # centred: the box the points span on the screen is symmetric about the middle on one axis
    assert min(abs(x.max() + x.min()), abs(y.max() + y.min())) < 0.2


def test_a_bad_arms_layout_is_refused_with_the_choices():
    from fltve_lab.errors import ConfigurationError
    from fltve_lab.lab.scene import LabScene

    with pytest.raises(ConfigurationError, match="view must be one of side by side, overlay, got 'sideways'"):
        LabScene.set_layout(object.__new__(LabScene), "sideways")


def test_the_readout_state_follows_the_clock_and_a_failure():
    from fltve_lab.lab.gui import arm_state

    class Arm:
        failure = None

    assert arm_state(Arm(), playing=False) == "paused"
    assert arm_state(Arm(), playing=True) == "running"
    failed = Arm()
    failed.failure = "FLTVE (18) paused: diverged"
    assert ">failed<" in arm_state(failed, playing=True)
