"""The lab over long runs (issue 14): FLTVE's cycle drift readout, the home gain control, the
status when the band is lost after whole periods, and the near-edge h warning, through the
engine's and the page's public interfaces. Independent references: the core's FltveController and
simulate() with the same settings, and the per-cycle figures of the issue's measurement."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from doubles import eventually

from fltve_lab.control.controllers import FltveController
from fltve_lab.run.cycles import per_cycle
from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.app import serve
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import HOME_GAIN_RANGE
from fltve_lab.lab.settings import HOME_GAIN_MAX, LabSettings
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.run.config import RunConfig
from fltve_lab.run.simulate import simulate
from fltve_lab.model.tasks import PostureTask

BAND_LOST_BY = 34_000  # steps at ι = 0.01 s: the paper's scheme first leaves its band in cycle 7 (< 336 s)




def _run_steps(engine: LabEngine, count: int, chunk: int = 4000):
    done = engine.latest.step
    while done < count:
        step = min(chunk, count - done)
        engine.step(step)
        done += step
        engine.wait_for(lambda s, done=done: s.step == done, timeout=120)
    return engine.latest


def test_home_gain_applies_at_the_next_step_like_the_core_controller(make_engine, planar6):
    engine = make_engine()
    _run_steps(engine, 300)
    engine.update(home_gain=0.5)
    snapshot = _run_steps(engine, 900)
    assert snapshot.epoch == 1 and snapshot.settings.home_gain == 0.5  # live, no restart
    q0 = np.array(planar6.q0)
    kin = planar6.kinematics
    controller = FltveController(kin, q0, dt=0.01, gain=0.1, limits=ConstantBand(q0, math.radians(15)),
                                 task=PostureTask())
    path = PaperPath(kin.position(q0))
    for k in range(900):
        if k == 300:
            controller.home_gain = 0.5
        controller.step(path.position(k * 0.01))
    np.testing.assert_allclose(snapshot.arms[0].state, controller.state, rtol=0, atol=1e-12)


def test_home_gain_is_validated_on_the_server_with_its_range():
    for bad in (-0.1, HOME_GAIN_MAX + 0.01, math.nan, math.inf, "0.1", True):
        with pytest.raises(ConfigurationError, match=r"home gain c \(1/s\) must be in \[0, 2\]"):
            LabSettings(home_gain=bad)
    assert LabSettings(home_gain=1).home_gain == 1.0


def test_long_run_in_the_lab_shows_the_cycle_drift_and_explains_the_lost_band(make_engine, planar6):
    engine = make_engine()
    snapshot = _run_steps(engine, BAND_LOST_BY)
    fltve = snapshot.arms[0]
    headless = simulate(RunConfig(duration=BAND_LOST_BY * 0.01), robot=planar6)
    # the readout is the core's cycle metric of the same run
    assert fltve.cycles.cycles == headless.cycles.cycles == 7
    np.testing.assert_allclose(fltve.cycles.cycle_change, headless.cycles.cycle_change, rtol=1e-6)
    figures = per_cycle(headless.q, headless.lower, headless.upper, 0.01, 48.0)
    np.testing.assert_allclose(fltve.cycles.cycle_change, figures.joint_change[-1], rtol=1e-6)
    assert fltve.max_violation > 0 and fltve.failure is None  # band lost, still running
    notice = fltve.notice
    assert notice is not None
    assert "after 6 periods of the path: this is drift of the self-motion" in notice
    assert "set **home gain c** > 0 (e.g. 0.1/s)" in notice
    assert f"{figures.joint_change[5]:.1e} rad elsewhere" in notice  # the change of the period before the loss
    assert snapshot.arms[1].notice is None  # the conventional arm keeps no band of its own


def test_with_the_home_gain_the_band_holds_and_nothing_is_flagged(make_engine):
    engine = make_engine(home_gain=0.1)
    snapshot = _run_steps(engine, BAND_LOST_BY)
    fltve = snapshot.arms[0]
    assert fltve.max_violation < 0 and fltve.notice is None
    assert fltve.cycles.cycles == 7 and fltve.cycles.cycle_change < 2e-5  # issue: 1.5e-5 after cycle 7


def test_the_page_has_the_home_gain_control_the_drift_readout_and_the_notice(planar6):
    lab = serve(planar6, port=0, block=False, shared=True, draw="server")
    try:
        gui, engine = lab.gui, lab.engine
        assert (gui.home_gain.min, gui.home_gain.max, gui.home_gain.step, gui.home_gain.value) == (*HOME_GAIN_RANGE, 0.0)
        assert gui.home_gain.label == "Home gain c (1/s)"
        assert eventually(lambda: "| cycle drift | – (first period) |" in gui.readouts.content)
        _run_steps(engine, BAND_LOST_BY)
        snapshot = engine.latest
        change = snapshot.arms[0].cycles.cycle_change
        assert eventually(lambda: f"| cycle drift | {change:.1e} rad (7 per.) |" in gui.readouts.content)
        assert eventually(lambda: gui.alert.visible and "drift of the self-motion" in gui.alert.content)
        gui.home_gain.value = 0.1  # the control reaches FLTVE's controller at once
        engine.wait_for(lambda s: s.settings.home_gain == 0.1)
        assert engine.runtime.arms[0].controller.home_gain == 0.1 and engine.latest.epoch == 1
        gui.lam.value = 23.6  # h = 0.236: inside (0, 0.2397) but within 5 % of it
        engine.wait_for(lambda s: s.settings.lam == 23.6)
        assert eventually(lambda: "within 5% of the stable limit" in gui.h_line.content
                           and "keep h below 0.2277" in gui.h_line.content)
        gui.lam.value = 10.0
        assert eventually(lambda: "stable for both" in gui.h_line.content)
    finally:
        lab.stop()


def test_a_barely_lost_band_keeps_its_digits_in_the_margin_readout():
    from fltve_lab.lab.gui import _margin

    assert "+3.8e-06° out" in _margin(6.66e-8)  # cycle 7 of the paper's scheme: +6.7e-8 rad
    assert _margin(-1e-4) == "-5.7e-03°" and _margin(-2e-4) == "-0.01°"
    assert _margin(math.radians(6.16)).startswith('<span style="color:#c81e1e"><b>+6.16° out')


# --- the home gain control through viser's own protocol (issue 10's server-side checks) ------


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        (5.0, "5 is outside [0, 2]"),
        (-0.1, "-0.1 is outside [0, 2]"),
        (0.105, "0.105 is not a multiple of its step 0.01 from 0"),
        (math.nan, "nan is not a finite number"),
        ("0.1", "expected a number, got '0.1'"),
    ],
)
def test_a_client_home_gain_outside_the_control_is_refused_on_the_server(planar6, bad, reason):
    import asyncio

    from hostile_client import WireClient

    lab = serve(planar6, port=0, block=False, shared=True, draw="server")
    try:
        async def scenario():
            client = await WireClient.open(f"ws://127.0.0.1:{lab.port}/")
            await client.ready()
            control = client.find("Home gain c (1/s)")
            await client.send_update(control.uuid, value=bad)
            await client.until(lambda: client.notifications)
            notes = client.notes()
            await client.close()
            return notes

        notes = asyncio.run(scenario())
        assert len(notes) == 1 and notes[0].startswith(f"'Home gain c (1/s)': {reason}")
        assert lab.engine.settings.home_gain == 0.0 and lab.engine.runtime.arms[0].controller.home_gain == 0.0
    finally:
        lab.stop()


def test_a_client_home_gain_on_the_grid_reaches_the_fltve_controller(planar6):
    import asyncio

    from hostile_client import WireClient

    lab = serve(planar6, port=0, block=False, shared=True, draw="server")
    try:
        async def scenario():
            client = await WireClient.open(f"ws://127.0.0.1:{lab.port}/")
            await client.ready()
            await client.send_update(client.find("Home gain c (1/s)").uuid, value=0.25)
            await client.pump(0.3)
            await client.close()

        asyncio.run(scenario())
        lab.engine.wait_for(lambda s: s.settings.home_gain == 0.25)
        assert lab.engine.runtime.arms[0].controller.home_gain == 0.25 and lab.gui.home_gain.value == 0.25
    finally:
        lab.stop()
