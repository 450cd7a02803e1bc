"""The lab's baseline choice: conventional (19), QP IK, or both, next to FLTVE.

Each baseline arm runs exactly what a headless run of the same settings runs (checked against
the core's controllers built here), has its own readouts and plot lines, and a failing QP pauses
that controller only.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from doubles import eventually
import qpsolvers

from fltve_lab.control.controllers import ConventionalController, FltveController
from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.gui import BASELINE_LABELS, _arm_rows, h_status
from fltve_lab.lab.settings import BASELINES, LabSettings
from fltve_lab.lab.snapshot import ARM_LABELS
from fltve_lab.model.limits import ConstantBand
from fltve_lab.model.paths import PaperPath
from fltve_lab.control.qp_ik import QpIkController
from fltve_lab.model.tasks import PostureTask




def headless(robot, names, dt=0.01, gain=0.1):
    """The controllers of ``names`` built from the core classes directly, and the paper's path."""
    q0 = np.array(robot.q0)
    kin = robot.kinematics
    band = ConstantBand(q0, math.radians(15.0))
    make = {
        "fltve": lambda: FltveController(kin, q0, dt=dt, gain=gain, limits=band, task=PostureTask()),
        "conventional": lambda: ConventionalController(kin, q0, dt=dt, gain=gain),
        "qp": lambda: QpIkController(kin, q0, dt=dt, gain=gain, limits=band, task=PostureTask()),
    }
    return [make[name]() for name in names], PaperPath(kin.position(q0))


@pytest.mark.parametrize("baseline", list(BASELINES))
def test_each_baseline_runs_what_the_core_runs(make_engine, planar6, baseline):
    engine = make_engine(baseline=baseline)
    engine.step(300)
    snapshot = engine.wait_for(lambda s: s.step == 300, 60)
    names = ("fltve", *BASELINES[baseline])
    assert tuple(arm.name for arm in snapshot.arms) == names
    assert len(snapshot.history.arms) == len(names)
    controllers, path = headless(planar6, names)
    for k in range(300):
        for controller in controllers:
            controller.step(path.position(k * 0.01))
    for arm, controller in zip(snapshot.arms, controllers):
        np.testing.assert_allclose(arm.state, controller.state, rtol=0, atol=1e-12)
        assert arm.label == ARM_LABELS[arm.name]
        assert arm.failure is None
    if "qp" in names:
        qp = snapshot.arms[names.index("qp")]
        assert qp.max_violation <= 1e-12  # the QP's band is hard ...
        assert qp.max_drift <= 1e-12  # ... and so is its posture


def test_a_baseline_change_restarts_every_arm_from_q0(make_engine, planar6):
    engine = make_engine()
    engine.step(50)
    engine.wait_for(lambda s: s.step == 50, 30)
    engine.update(baseline="both")
    snapshot = engine.wait_for(lambda s: len(s.arms) == 3, 30)
    assert snapshot.step == 0 and snapshot.epoch == 2
    for arm in snapshot.arms:
        np.testing.assert_array_equal(arm.q, planar6.q0)


def test_a_bad_baseline_is_refused_and_changes_nothing(make_engine):
    engine = make_engine(baseline="qp")
    with pytest.raises(ConfigurationError, match="unknown baseline 'osqp'; choose one of: conventional, qp, both"):
        engine.update(baseline="osqp")
    assert engine.settings.baseline == "qp"
    with pytest.raises(ConfigurationError, match="unknown baseline"):
        LabSettings(baseline="QP IK (pink)")  # a page label is not a setting


def test_a_failing_qp_pauses_that_controller_only(make_engine, monkeypatch):
    engine = make_engine(baseline="both")
    engine.step(20)
    engine.wait_for(lambda s: s.step == 20, 30)
    real = qpsolvers.solve_problem

    def no_solution(problem, solver, **options):
        solution = real(problem, solver, **options)
        solution.found = False  # what an infeasible QP reports
        return solution

    monkeypatch.setattr(qpsolvers, "solve_problem", no_solution)
    engine.step(30)
    snapshot = engine.wait_for(lambda s: s.step == 50, 30)
    fltve, conventional, qp = snapshot.arms
    assert qp.failure is not None
    assert qp.failure.startswith("QP IK (pink) paused: diverged at step 20 (t = 0.2 s): QP IK (daqp) found no solution")
    assert qp.steps == 20
    assert fltve.failure is None and conventional.failure is None
    assert fltve.steps == conventional.steps == 50
    monkeypatch.setattr(qpsolvers, "solve_problem", real)
    engine.reset()
    snapshot = engine.wait_for(lambda s: s.epoch == 2, 30)
    assert [arm.failure for arm in snapshot.arms] == [None, None, None]


def test_readouts_have_a_column_per_arm_with_its_numbers(make_engine):
    engine = make_engine(baseline="both")
    engine.step(100)
    snapshot = engine.wait_for(lambda s: s.step == 100, 30)
    table = _arm_rows(snapshot).splitlines()
    assert table[0] == "| | FLTVE (18) | conventional (19) | QP IK (pink) |"
    error_row = table[2].split(" | ")
    assert error_row[1:] == [f"{arm.error:.2e} m" for arm in snapshot.arms[:2]] + [f"{snapshot.arms[2].error:.2e} m |"]


def test_h_status_names_the_qp_range_only_when_it_runs():
    assert "QP IK" not in h_status(LabSettings())[0]
    line, warns = h_status(LabSettings(baseline="qp"))
    assert "h < 2 (QP IK)" in line and not warns
    # h = 0.26: unstable for (18) only; QP IK's Euler step is stable up to h = 2
    line, warns = h_status(LabSettings(baseline="both", lam=26.0))
    assert warns and "FLTVE" in line and "QP IK" not in line


def test_page_labels_cover_every_baseline():
    assert set(BASELINE_LABELS) == set(BASELINES)
    assert len(set(BASELINE_LABELS.values())) == len(BASELINES)


def test_the_page_draws_each_baseline_in_its_colour_with_its_own_lines(planar6):
    from fltve_lab.lab.app import serve
    from fltve_lab.lab.plots import log_error
    from fltve_lab.lab.arm_meshes import COLORS

    lab = serve(planar6, port=0, block=False, shared=True, draw="server")
    try:
        lab.engine.update(baseline="both")
        lab.engine.step(200)
        snapshot = lab.engine.wait_for(lambda s: s.step == 200 and len(s.arms) == 3, 60)
        plots, scene = lab.plots, lab.scene
        assert eventually(lambda: [s["label"] for s in plots.error.series]
                           == ["t (s)", "FLTVE (18)", "conventional (19)", "QP IK (pink)"])
        strokes = [s["stroke"] for s in plots.error.series[1:]]
        assert strokes == [f"rgba({r}, {g}, {b}, 1.0)" for r, g, b in (COLORS[n] for n in ("fltve", "conventional", "qp"))]
        assert len(set(str(s.get("dash")) for s in plots.error.series[1:])) == 3  # solid, dashed, dotted
        assert len(plots.joints.series) == 1 + 2 + 3 * 6  # t, ±1 band, 6 joints × 3 controllers
        assert len(plots.joint_sum.series) == 4
        assert len(plots.slack.chart.series) == 1 + 1 + 6 + 2  # t, 0, FLTVE joints, worst of each baseline
        # the charts show the snapshot's numbers: the QP line is the QP arm's log₁₀ error
        assert eventually(lambda: plots.error.data[0].size == lab.engine.latest.history.time.size
                           and lab.engine.latest.step == 200)
        latest = lab.engine.latest
        np.testing.assert_allclose(plots.error.data[3], log_error(latest.history.arms[2].error))
        np.testing.assert_allclose(plots.joint_sum.data[3], latest.history.arms[2].task_value)
        # three arms in the scene, the baselines as ghosts of their own colour
        assert [arm.name for arm in scene.arms] == ["fltve", "conventional", "qp"]
        assert scene.arms[0].ghost_rgba is None
        ghosts = [arm.ghost_rgba[:3] for arm in scene.arms[1:]]
        assert ghosts == [tuple(c / 255 for c in COLORS[n]) for n in ("conventional", "qp")] and ghosts[0] != ghosts[1]
        for trace, name in zip(scene.traces, ("fltve", "conventional", "qp")):
            np.testing.assert_array_equal(np.unique(trace.colors.reshape(-1, 3), axis=0), [COLORS[name]])
        assert eventually(lambda: "QP IK (pink)" in lab.gui.readouts.content)
        assert f"{latest.arms[2].error:.2e} m" in lab.gui.readouts.content
        # back to one baseline: the QP arm, its trace and its lines go
        lab.engine.update(baseline="conventional")
        assert eventually(lambda: [arm.name for arm in scene.arms] == ["fltve", "conventional"])
        assert eventually(lambda: len(plots.error.series) == 3)
        assert eventually(lambda: "QP IK" not in lab.gui.readouts.content)
    finally:
        lab.stop()


def test_a_baseline_sent_by_a_client_is_checked_then_applied_and_shown_to_every_tab(planar6):
    """Through viser's own protocol: an option of the control is applied (every tab shows it);
    a value that is no option was refused before viser applied it (tests/test_lab_attacks.py)."""
    import asyncio

    from hostile_client import WireClient

    from fltve_lab.lab.app import serve

    lab = serve(planar6, port=0, block=False, shared=True, draw="server")

    async def scenario():
        url = f"ws://127.0.0.1:{lab.port}/"
        sender, observer = await WireClient.open(url), await WireClient.open(url)
        await asyncio.gather(sender.ready(), observer.ready())
        control = sender.find("Baseline")
        since = len(observer.received)
        await sender.send_update(control.uuid, value="both: (19) and QP IK")
        seen = lambda: [m["updates"]["value"] for m in observer.received[since:]  # noqa: E731
                        if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == control.uuid]
        await observer.until(lambda: "both: (19) and QP IK" in seen())
        for client in (sender, observer):
            await client.close()
        return sender.notes()

    try:
        notes = asyncio.run(scenario())
        assert notes == []
        assert lab.engine.settings.baseline == "both"
        snapshot = lab.engine.wait_for(lambda s: [a.name for a in s.arms] == ["fltve", "conventional", "qp"], 30)
        assert snapshot.step == 0
    finally:
        lab.stop()
