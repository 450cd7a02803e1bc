"""The lab under attack (issue 10), through viser's own websocket protocol.

Each test opens raw websocket clients that speak viser's protocol as its browser client does
(:mod:`hostile_client`: msgpack messages, the camera message that makes a client "connected",
zstd-framed server windows), sends what the hostile trial sent, and checks what the lab does and
what every tab is shown. A second, well-behaved client stands for the other tabs.
"""

from __future__ import annotations

import asyncio
import logging
import math

import pytest
from hostile_client import WireClient, attack, check_lab_works

from fltve_lab.lab import snapshot as snapshot_module
from fltve_lab.lab.app import serve
from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.gui import PATH_LABELS
from fltve_lab.lab.inputs import MAX_NOTIFICATIONS
from fltve_lab.lab.plots import ALL_JOINTS, joint_index
from fltve_lab.lab.security import LOG_LINE_CHARS
from fltve_lab.lab.server import LabServer
from fltve_lab.lab.settings import LabSettings
from fltve_lab.lab.text import LOG_EXCERPT
from fltve_lab.model.robots import load_robot


@pytest.fixture
def lab(planar6):
    server = serve(planar6, port=0, block=False, shared=True, draw="server")
    yield server
    server.stop()


def url_of(lab) -> str:
    return f"ws://127.0.0.1:{lab.port}/"


async def two_clients(lab) -> tuple[WireClient, WireClient]:
    """An attacker and an observer (another tab), both connected and up to date."""
    attacker, observer = await WireClient.open(url_of(lab)), await WireClient.open(url_of(lab))
    await asyncio.gather(attacker.ready(), observer.ready())
    return attacker, observer


def values_seen(client: WireClient, uuid: str, since: int) -> list:
    return [m["updates"]["value"] for m in client.received[since:]
            if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid and "value" in m.get("updates", {})]


# --- only `value` may come from a client ---------------------------------------------------


def test_a_client_cannot_unhook_or_remove_a_control(lab):
    # {"update_cb": []} used to unhook λ for every tab; {"removed": true} killed Play/Pause/Reset.
    async def scenario():
        attacker, observer = await two_clients(lab)
        lam, run = attacker.find("λ (1/s)").uuid, attacker.find("Simulation").uuid
        await attacker.send_update(lam, update_cb=[])
        await attacker.send_update(run, removed=True)
        await attacker.send_update(lam, value=20.0, sync_cb=None)  # a value smuggled with a field
        await attacker.until(lambda: len(attacker.notifications) >= 3)
        # The other tab drives the lab as before.
        await observer.send_update(lam, value=12.5)
        await observer.send_update(run, value="Play")
        notes = attacker.notes()
        for client in (attacker, observer):
            await client.close()
        return notes

    notes = asyncio.run(scenario())
    assert notes == [
        "'λ (1/s)': a client may only send its value, not ['update_cb']",
        "'Simulation': a client may only send its value, not ['removed']",
        "'λ (1/s)': a client may only send its value, not ['sync_cb', 'value']",
    ]
    # a slider's value applies once it has been still for SETTLE_S
    snapshot = lab.engine.wait_for(lambda s: s.step > 10 and s.settings.lam == 12.5)
    assert snapshot.settings.lam == 12.5 and snapshot.playing
    assert lab.gui.lam._impl.update_cb and not lab.gui.run_buttons._impl.removed
    assert lab.inputs.refusals["field"] == 3


# --- values are checked against the control's own options and range -----------------------


@pytest.fixture
def recording_lab(planar6):
    """The lecture lab, its engine built with a loader that records every robot it loads."""
    loaded: list[str] = []

    def engine(robot, settings, path_scale):
        return LabEngine(robot, settings, path_scale=path_scale, loader=lambda name: loaded.append(name) or load_robot(name))

    server = LabServer(planar6, "127.0.0.1", 0, LabSettings(), 1.0, shared=True, draw="server", engine_factory=engine)
    yield server, loaded
    server.stop()


def test_the_robot_dropdown_takes_no_server_path_and_is_no_existence_oracle(recording_lab):
    # /proc/kmsg hung the engine, /proc/self/mem looped at 50-62 % CPU, and the error told
    # whether a file exists and whether it is XML.
    lab, loaded = recording_lab
    paths = ["/proc/kmsg", "/proc/self/mem", "/etc/passwd", "/no/such/file.urdf", "fltve_lab/assets/planar6.urdf"]

    async def scenario():
        attacker, observer = await two_clients(lab)
        robot = attacker.find("Robot · restarts").uuid
        since = len(observer.received)
        for path in paths:
            await attacker.send_update(robot, value=path)
        await asyncio.gather(attacker.until(lambda: len(attacker.notifications) >= len(paths)), observer.pump(0.5))
        seen = values_seen(observer, robot, since)
        notes = attacker.notes()
        resets = values_seen(attacker, robot, 0)
        for client in (attacker, observer):
            await client.close()
        return notes, seen, resets

    notes, seen, resets = asyncio.run(scenario())
    options = "planar6, planar3, planar12, arm7"
    assert len(notes) == len(paths)
    for path, note in zip(paths, notes):
        # The same sentence whether the file exists, is XML, or is a device: no oracle.
        assert note.startswith(f"'Robot · restarts': {path!r} is not one of its options ({options}")
    assert loaded == [] and seen == []  # never loaded; no other tab saw the path
    assert resets and set(resets) == {"planar6"}  # the sender's dropdown is put back (coalesced by viser)
    assert lab.engine.settings.robot == "planar6" and lab.engine.latest.message is None


@pytest.mark.parametrize(
    ("label", "bad", "in_force", "reason"),
    [
        ("λ (1/s)", 1e4, 10.0, "10000 is outside [0.5, 300]"),
        ("λ (1/s)", math.nan, 10.0, "nan is not a finite number"),
        ("λ (1/s)", 1e308, 10.0, "1e+308 is outside [0.5, 300]"),
        ("λ (1/s)", 10.25, 10.0, "10.25 is not a multiple of its step 0.5 from 0.5"),
        ("λ (1/s)", "10", 10.0, "expected a number, got '10'"),
        ("Limit width ± (°)", 180.0, 15.0, "180 is outside [1, 90]"),
        ("Speed (sim s / wall s)", 100.0, 1.0, "100 is outside [0.05, 4]"),
        ("ι (sampling gap, s)", "1e-12", "0.01", "'1e-12' is not one of its options (0.1, 0.05, 0.02, 0.01"),
        ("Posture task Σq̇ = 0 (layer 4)", 1, True, "expected true or false, got 1"),
        ("Noise seed", 2**40, 0, "1.09951e+12 is outside [0, 2.14748e+09]"),
        ("σ_q joints (rad)", -0.1, 0.0, "-0.1 is outside [0, 0.1]"),
        ("Simulation", "Explode", "Play", "'Explode' is not one of its options (Play, Pause, Step, Reset)"),
        ("Baseline", "qp", "conventional (19)",
         "'qp' is not one of its options (conventional (19), QP IK (pink), both: (19) and QP IK)"),
    ],
)
def test_a_value_outside_the_control_is_refused_shown_to_the_sender_and_no_tab_keeps_it(lab, label, bad, in_force, reason):
    async def scenario():
        attacker, observer = await two_clients(lab)
        control = attacker.find(label)
        since = len(observer.received)
        await attacker.send_update(control.uuid, value=bad)
        await asyncio.gather(attacker.until(lambda: attacker.notifications and values_seen(attacker, control.uuid, 0)),
                             observer.pump(0.5))
        result = (attacker.notes(), values_seen(attacker, control.uuid, 0),
                  values_seen(observer, control.uuid, since))
        for client in (attacker, observer):
            await client.close()
        return result

    before = lab.engine.settings
    notes, to_sender, to_observer = asyncio.run(scenario())
    assert len(notes) == 1 and notes[0].startswith(f"'{label}': {reason}")
    assert to_sender == [in_force]  # its control shows the value in force again
    assert to_observer == []  # the other tab never saw the refused value
    assert lab.engine.settings == before


def test_an_accepted_value_applies_and_every_tab_shows_it(lab):
    async def scenario():
        attacker, observer = await two_clients(lab)
        lam = attacker.find("λ (1/s)").uuid
        since = len(observer.received)
        await attacker.send_update(lam, value=12.5)
        await observer.until(lambda: 12.5 in values_seen(observer, lam, since))
        seen = values_seen(observer, lam, since)
        for client in (attacker, observer):
            await client.close()
        return seen

    assert asyncio.run(scenario())[-1] == 12.5
    # a slider's value applies once it has been still for SETTLE_S
    assert lab.engine.wait_for(lambda s: s.settings.lam == 12.5).settings.lam == 12.5 and lab.gui.lam.value == 12.5


def test_an_engine_refusal_puts_every_tab_back_to_the_value_in_force(lab, monkeypatch):
    # A value the control offers but the engine refuses: viser has already shown it in every
    # tab; the display then puts every tab back to what the engine runs.
    from fltve_lab.errors import ConfigurationError

    update = lab.engine.update

    def refusing(**changes):
        if "lam" in changes:
            raise ConfigurationError("λ refused for this test")
        return update(**changes)

    monkeypatch.setattr(lab.engine, "update", refusing)

    async def scenario():
        attacker, observer = await two_clients(lab)
        lam = attacker.find("λ (1/s)").uuid
        since = len(observer.received)
        await attacker.send_update(lam, value=12.5)
        await asyncio.gather(attacker.until(lambda: attacker.notifications),
                             observer.until(lambda: values_seen(observer, lam, since)[-1:] == [10.0]))
        result = values_seen(observer, lam, since), attacker.notes()
        for client in (attacker, observer):
            await client.close()
        return result

    seen, notes = asyncio.run(scenario())
    # Back to the value in force. viser may never deliver the refused 12.5 to the observer:
    # its buffer replaces a control's pending value by the newer one (the display's reset), so
    # the transient shows only when the reset comes after viser's send window.
    assert seen[-1] == 10.0 and set(seen) <= {12.5, 10.0} and seen in ([12.5, 10.0], [10.0])
    assert notes == ["λ refused for this test"]
    assert lab.gui.lam.value == 10.0 and lab.engine.settings.lam == 10.0


def test_an_unknown_joints_shown_value_cannot_freeze_the_page(lab):
    # "joint 99" used to raise in every display frame: status, readouts and charts froze.
    async def scenario():
        attacker, observer = await two_clients(lab)
        await attacker.send_update(attacker.find("Joints shown").uuid, value="joint 99")
        await attacker.until(lambda: attacker.notifications)
        t0 = observer.sim_time()
        lab.engine.step(25)
        await observer.until(lambda: observer.sim_time() == 0.25)
        t1 = observer.sim_time()
        for client in (attacker, observer):
            await client.close()
        return t0, t1, attacker.notes()

    t0, t1, notes = asyncio.run(scenario())
    assert notes[0].startswith("'Joints shown': 'joint 99' is not one of its options (all joints (normalised)")
    assert (t0, t1) == (0.0, 0.25)  # the other tab's status line still follows the engine
    # Defence in depth: even a stale choice that reaches the charts shows all joints.
    options = lab.plots.joint_selector.options
    assert joint_index("q9 (gone)", options) is None and joint_index(ALL_JOINTS, options) is None
    assert joint_index("q2 (joint2)", options) == 1


def test_a_client_that_never_reported_its_camera_changes_nothing(lab):
    # viser applies and broadcasts such a client's values but runs no callback: every tab
    # would show a value the lab never received.
    async def scenario():
        observer = await WireClient.open(url_of(lab))
        await observer.ready()
        lam = observer.find("λ (1/s)").uuid
        from websockets.asyncio.client import connect

        from wire import SUBPROTOCOL
        import msgspec

        since = len(observer.received)
        async with connect(url_of(lab), subprotocols=[SUBPROTOCOL]) as silent:
            await silent.send(msgspec.msgpack.encode({"type": "GuiUpdateMessage", "uuid": lam, "updates": {"value": 250.0}}))
            await observer.pump(0.6)
        seen = values_seen(observer, lam, since)
        await observer.close()
        return seen

    assert asyncio.run(scenario()) == []
    assert lab.gui.lam.value == 10.0 and lab.engine.settings.lam == 10.0
    assert lab.inputs.refusals["not connected"] == 1


def test_refusal_notifications_per_client_are_bounded(lab):
    async def scenario():
        attacker = await WireClient.open(url_of(lab))
        await attacker.ready()
        lam = attacker.find("λ (1/s)").uuid
        for _ in range(3 * MAX_NOTIFICATIONS):
            await attacker.send_update(lam, value=1e9)
        await attacker.until(lambda: lab.inputs.refusals["value"] == 3 * MAX_NOTIFICATIONS)
        await attacker.pump(0.5)  # anything beyond the bound would have been queued by now
        count = len(attacker.notifications)
        await attacker.close()
        return count

    assert asyncio.run(scenario()) == MAX_NOTIFICATIONS
    assert lab.inputs.refusals["value"] == 3 * MAX_NOTIFICATIONS


# --- resources -----------------------------------------------------------------------------


def test_one_download_in_flight_per_client(lab, monkeypatch):
    # 200 clicks from a client that stops reading grew RSS from 331 to 490 MB.
    built = []
    real = snapshot_module.export_zip
    monkeypatch.setattr("fltve_lab.lab.gui.export_zip", lambda run: built.append(1) or real(run))
    lab.engine.step(200)
    lab.engine.wait_for(lambda s: s.step == 200)

    async def scenario():
        client = await WireClient.open(url_of(lab))
        await client.ready()
        download = client.find("Download run (CSV)").uuid
        for _ in range(200):  # and never read
            await client.send_update(download, value=True)
        await asyncio.sleep(1.5)

        def starts() -> list:
            return [m for m in client.received if m.get("type") == "FileTransferStartDownload"]

        await client.until(lambda: built and len(starts()) == len(built)
                                and any("still on its way" in note for note in client.notes()))
        waits = [note for note in client.notes() if "still on its way" in note]
        starts = starts()
        await client.close()
        return len(waits), len(starts)

    waits, starts = asyncio.run(scenario())
    assert len(built) <= 2, f"{len(built)} zips built for one client"
    assert starts == len(built) and waits >= 1
    # Once the client has read its download, the next one is sent.
    async def again():
        client = await WireClient.open(url_of(lab))
        await client.ready()
        download = client.find("Download run (CSV)").uuid
        for k in (1, 2):
            await client.send_update(download, value=True)
            await client.until(lambda k=k: len([m for m in client.received
                                                     if m.get("type") == "FileTransferStartDownload"]) == k)
        starts = [m for m in client.received if m.get("type") == "FileTransferStartDownload"]
        await client.close()
        return len(starts)

    assert asyncio.run(again()) == 2


def test_a_download_before_anything_was_recorded_is_explained(lab):
    async def scenario():
        client = await WireClient.open(url_of(lab))
        await client.ready()
        await client.send_update(client.find("Download run (CSV)").uuid, value=True)
        await client.until(lambda: client.notifications)
        notes = client.notes()
        await client.close()
        return notes

    assert asyncio.run(scenario()) == ["nothing recorded yet: press Play or Step first"]


def test_log_lines_quote_bounded_excerpts(lab, caplog):
    caplog.set_level(logging.DEBUG)

    async def scenario():
        import msgspec

        client = await WireClient.open(url_of(lab))
        await client.ready()
        await client.send_update(client.find("Robot · restarts").uuid, value="z" * 200_000)
        await client.send_update(client.find("λ (1/s)").uuid, value="9" * 200_000)
        await client.until(lambda: lab.inputs.refusals["value"] == 2)
        await client.ws.send(msgspec.msgpack.encode({"type": "NoSuchMessage" + "x" * 200_000}))
        await client.until(lambda: client.closed)  # viser drops a client it cannot decode
        await client.close()

    asyncio.run(scenario())
    formatter = logging.Formatter()  # as any log handler formats a record, traceback included
    lines = [line for record in caplog.records for line in formatter.format(record).splitlines()]
    assert any("NoSuchMessage" in line for line in lines)
    assert any("a text of 200000 characters (at most 1000)" in line for line in lines)
    assert max(len(line) for line in lines) <= LOG_LINE_CHARS + 40
    assert LOG_EXCERPT < LOG_LINE_CHARS


# --- the hostile client script --------------------------------------------------------------


def test_the_hostile_client_script_leaves_the_lab_working_for_another_client(lab):
    sent = asyncio.run(attack(url_of(lab), seconds=3.0))
    assert sent["bad values"] > 0 and sent["internal fields"] > 0 and sent["huge"] > 0 and sent["downloads"] > 0
    assert lab.engine.running and lab.display_errors == 0
    problems = asyncio.run(check_lab_works(url_of(lab), timeout=20.0))
    assert problems == []
    assert lab.engine.settings.robot == "planar3" and lab.engine.settings.formula == "euler"  # the check's changes
    assert PATH_LABELS["circle"] == lab.gui.path.value and lab.plots.joint_selector.value != ALL_JOINTS
