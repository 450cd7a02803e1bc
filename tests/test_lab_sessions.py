"""Per-tab sessions (issue 12): each tab its own lab, a reload resumes it, an idle session is
closed and freed, the cap refuses the next tab with a message, lecture mode's viewers are
read-only server-side, and one broken session never affects another.

Tabs are raw websocket clients speaking viser's protocol as its browser client does
(:mod:`tests.wire`); the idle timeout runs on an injected clock (no wall-clock sleeps).
"""

from __future__ import annotations

import asyncio
import gc
import weakref

import numpy as np
import pytest

from fltve_lab.lab.lecture import VIEWER_NOTE
from fltve_lab.lab.server import LabServer
from fltve_lab.lab.sessions import SessionIds, full_message, idle_message, release_memory
from fltve_lab.lab.settings import LabSettings
from tests.doubles import eventually
from tests.wire import Tab, http_get, open_tab

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


def make_lab(robot, **options) -> LabServer:
    return LabServer(robot, "127.0.0.1", 0, LabSettings(), 1.0, **options)


def run(coroutine):
    return asyncio.run(coroutine)


async def ready_tab(base: str, path: str = "/", cookies=None):
    tab = open_tab(base, path, cookies)
    await tab.connect()
    assert await tab.until(lambda: tab.find("Joints shown") is not None), "the page never got its controls"
    return tab


def base_url(lab: LabServer) -> str:
    return f"http://127.0.0.1:{lab.port}"


def session_of(lab: LabServer, tab):
    session = lab.sessions.get(tab.session_id)
    assert session is not None, f"no session {tab.session_id}"
    return session


def test_session_ids_are_unguessable_and_validated():
    ids = SessionIds(secret=b"k" * 32)
    minted = {ids.mint() for _ in range(200)}
    assert len(minted) == 200 and all(ids.valid(i) for i in minted)
    one = next(iter(minted))
    random_part, mac = one.split(".")
    assert len(random_part) == 22  # 128 bits
    assert not ids.valid(f"{random_part}.{'A' * 16}"), "a made-up HMAC is refused"
    assert not SessionIds(secret=b"other" * 8).valid(one), "another process's id is refused"
    assert not ids.valid("../../etc") and not ids.valid("") and not ids.valid(one + "x")
    assert ids.from_path(f"/s/{one}/?token=abc") == one and ids.from_path("/") is None


def test_two_tabs_are_two_labs_each_engine_runs_its_own_lambda(planar6):
    lab = make_lab(planar6)
    try:
        async def scenario():
            first, second = await ready_tab(base_url(lab)), await ready_tab(base_url(lab))
            assert first.session_id != second.session_id, "two tabs of one browser get two sessions"
            await first.update("λ (1/s)", 4.0)
            await second.update("λ (1/s)", 17.5)
            await first.update("Simulation", "Play")
            for tab, lam in ((first, 4.0), (second, 17.5)):
                engine = session_of(lab, tab).engine
                engine.wait_for(lambda s, lam=lam: s.settings.lam == lam, timeout=10)
                gains = [arm.controller.gain for arm in engine.runtime.arms]
                np.testing.assert_allclose(gains, [lam * 0.01] * 2, rtol=0, atol=1e-15)
            # Play in the first tab runs the first lab only.
            session_of(lab, first).engine.wait_for(lambda s: s.time > 0.2, timeout=10)
            assert session_of(lab, second).engine.latest.step == 0
            # Each page shows its own λ line.
            assert await first.until(lambda: "h = λι = 4 × 0.01 = 0.04" in first.markdown(r"h = λι"))
            assert await second.until(lambda: "h = λι = 17.5 × 0.01 = 0.175" in second.markdown(r"h = λι"))
            await first.close()
            await second.close()

        run(scenario())
    finally:
        lab.stop()


def test_a_reload_resumes_the_session(planar6):
    lab = make_lab(planar6)
    try:
        async def scenario():
            tab = await ready_tab(base_url(lab))
            await tab.update("λ (1/s)", 12.5)
            await tab.update("Simulation", "Play")
            engine = session_of(lab, tab).engine
            engine.wait_for(lambda s: s.time > 0.5 and s.settings.lam == 12.5, timeout=10)
            await tab.close()  # the tab reloads: its websocket closes, the page path stays
            assert await _eventually(lambda: not session_of(lab, tab).views)
            before = engine.latest.time
            reloaded = await ready_tab(base_url(lab), tab.path, tab.cookies)
            assert reloaded.session_id == tab.session_id
            assert session_of(lab, reloaded).engine is engine, "the same engine, not a new one"
            assert await reloaded.until(lambda: reloaded.sim_time() >= before)
            assert reloaded.find("λ (1/s)").value == 12.5
            assert "12.5 × 0.01" in reloaded.markdown(r"h = λι")
            assert len(lab.sessions) == 1
            await reloaded.close()

        run(scenario())
    finally:
        lab.stop()


async def _eventually(predicate, timeout: float = 10.0) -> bool:
    for _ in range(int(timeout / 0.05)):
        if predicate():
            return True
        await asyncio.sleep(0.05)
    return predicate()


def test_a_forged_session_link_is_refused(planar6):
    lab = make_lab(planar6)
    try:
        forged = "A" * 22 + "." + "B" * 16
        status, headers, _, _ = http_get(base_url(lab), f"/s/{forged}/")
        assert status == 303 and headers["location"] == "/"
        status, headers, _, _ = http_get(base_url(lab), "/")
        assert status == 303 and lab.sessions.ids.valid(headers["location"].strip("/").split("/")[1])
        assert len(lab.sessions) == 0, "a page load alone opens no session"
    finally:
        lab.stop()


def _rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def test_an_idle_session_is_closed_with_a_message_and_its_memory_freed(planar6, fake_clock):
    clock = fake_clock
    lab = make_lab(planar6, clock=clock, idle_s=600.0, grace_s=300.0)
    try:
        async def cycle(count: int) -> list:
            tabs = [await ready_tab(base_url(lab)) for _ in range(count)]
            for tab in tabs:
                await tab.update("Simulation", "Play")
            engines = [weakref.ref(session_of(lab, tab).engine) for tab in tabs]
            await asyncio.sleep(0.5)
            clock.now += 601.0  # no input for longer than the idle timeout
            closed = lab.sessions.reap()
            assert len(closed) == count and len(lab.sessions) == 0
            release_memory()  # what the display loop does after a reap
            for tab in tabs:
                assert await tab.until(lambda tab=tab: "This lab session is closed" in tab.markdown("closed")), \
                    "the tab is told why"
                assert idle_message(600.0) in tab.markdown("closed")
                assert not any(c.label == "λ (1/s)" for c in tab.controls.values()), "its controls are gone"
                await tab.close()
            return engines

        run(cycle(2))  # warm up: allocator pools, numba, viser buffers
        gc.collect()
        baseline = _rss_mb()
        engines = run(cycle(6))
        # An engine's thread and the display's round in progress let go of it once they end.
        assert eventually(lambda: gc.collect() >= 0 and all(ref() is None for ref in engines)), \
            "a closed session's engine is freed"
        first = _rss_mb()
        run(cycle(6))
        gc.collect()
        second = _rss_mb()
        # Memory of closed sessions is reused, not kept. Six kept sessions would cost ~36 MB
        # (6 MB each, README); a process's RSS inside a long suite moves by several MB on its
        # own (8.5 MB measured in one CI run), so the bounds are half of what keeping them costs.
        assert second - first < 18.0, (baseline, first, second)
        assert second - baseline < 36.0, (baseline, first, second)
    finally:
        lab.stop()


def test_a_tab_without_tabs_for_the_grace_period_is_closed(planar6, fake_clock):
    clock = fake_clock
    lab = make_lab(planar6, clock=clock, grace_s=600.0)
    try:
        async def scenario():
            tab = await ready_tab(base_url(lab))
            await tab.close()
            assert await _eventually(lambda: not session_of(lab, tab).views)
            clock.now += 599.0
            assert lab.sessions.reap() == [] and len(lab.sessions) == 1, "kept during the grace period"
            clock.now += 2.0
            assert len(lab.sessions.reap()) == 1 and len(lab.sessions) == 0

        run(scenario())
    finally:
        lab.stop()


def test_the_cap_refuses_the_next_tab_with_the_message(planar6):
    lab = make_lab(planar6, max_sessions=2)
    try:
        async def scenario():
            tabs = [await ready_tab(base_url(lab)) for _ in range(2)]
            status, headers, body, _ = http_get(base_url(lab), "/")
            assert status == 503 and headers["retry-after"] == "60"
            assert full_message(2).encode() in body and b"The lab is full" in body
            # A tab that got its page before the cap was reached is told in the page.
            path = f"/s/{lab.sessions.ids.mint()}/"
            raced = Tab(base_url(lab), path, {})
            await raced.connect()
            assert await raced.until(lambda: full_message(2) in raced.markdown("The lab is full"))
            assert len(lab.sessions) == 2
            # A reload of an open session is not a new session: it is let in.
            again = await ready_tab(base_url(lab), tabs[0].path)
            assert again.session_id == tabs[0].session_id
            for tab in (*tabs, raced, again):
                await tab.close()

        run(scenario())
    finally:
        lab.stop()


def test_lecture_viewer_is_refused_server_side_and_follows_the_presenter(planar6):
    lab = make_lab(planar6, shared=True, presenter_token="lecturer-token-1", local_presenter=False)
    try:
        async def scenario():
            presenter = open_tab(base_url(lab), "/?presenter=lecturer-token-1")
            assert "fltve_lab_presenter_%d" % lab.port in presenter.cookies
            await presenter.connect()
            viewer = await ready_tab(base_url(lab))
            assert await presenter.until(lambda: presenter.find("λ (1/s)") is not None)
            assert await viewer.until(lambda: VIEWER_NOTE in viewer.markdown("Following the presenter"))
            assert await viewer.until(lambda: viewer.find("λ (1/s)").props.get("disabled") is True), \
                "the viewer's controls are visibly disabled"
            assert await presenter.until(lambda: presenter.markdown("Presenting"))
            assert presenter.find("λ (1/s)").props.get("disabled") is False
            await viewer.update("λ (1/s)", 20.0)
            await viewer.update("Simulation", "Play")
            await viewer.pump(0.5)
            assert lab.engine.settings.lam == 10.0 and not lab.engine.settings.playing, "refused server-side"
            assert lab.lecture.refused["change"] == 2
            await presenter.update("λ (1/s)", 30.0)
            lab.engine.wait_for(lambda s: s.settings.lam == 30.0)
            assert await viewer.until(lambda: viewer.find("λ (1/s)").value == 30.0), "the viewer follows"
            assert await viewer.until(lambda: "30 × 0.01" in viewer.markdown(r"h = λι"))
            # Take a copy: a session of the viewer's own with the lecturer's settings.
            await viewer.update("Take a copy", True)
            assert await viewer.until(lambda: "open your lab" in viewer.markdown("Your copy"))
            link = viewer.markdown("Your copy").split("](")[1].split(")")[0]
            copy = await ready_tab(base_url(lab), link)
            session = session_of(lab, copy)
            session.engine.wait_for(lambda s: s.settings.lam == 30.0)
            await copy.update("λ (1/s)", 5.0)
            session.engine.wait_for(lambda s: s.settings.lam == 5.0)
            assert lab.engine.settings.lam == 30.0, "the copy is the student's own"
            for tab in (presenter, viewer, copy):
                await tab.close()

        run(scenario())
    finally:
        lab.stop()


def test_a_malformed_cookie_from_another_app_does_not_hide_the_presenter():
    """The presenter cookie is read as tolerantly as the access token (policy.cookie_values):
    SimpleCookie gave up on the whole header at the first cookie it could not parse."""
    from types import SimpleNamespace

    from websockets.datastructures import Headers

    from fltve_lab.lab.lecture import Lecture, presenter_cookie_name

    server = SimpleNamespace(get_port=lambda: 8123)
    cookie = f"{presenter_cookie_name(8123)}=lecturer-token-1"
    connections = {}
    for client_id, header in enumerate((f'broken="a\\b; {cookie}', f"x=[1,2]; {cookie}", 'broken="a\\b; other=1')):
        request = SimpleNamespace(headers=Headers(Host="lab.example.org", Cookie=header))
        connections[client_id] = SimpleNamespace(request=request, remote_address=("203.0.113.9", 5000))
    lecture = Lecture(server, None, "lecturer-token-1", connections, local_presenter=False, gate=False)
    assert [lecture.is_presenter(client_id) for client_id in connections] == [True, True, False]



def test_a_presenter_token_with_raw_non_ascii_bytes_is_refused_not_a_server_error():
    """websockets keeps a request's raw non-ASCII bytes as surrogates: the presenter token is
    compared as bytes like the access token (a plain encode() raised, an HTTP 500)."""
    from types import SimpleNamespace

    from fltve_lab.lab.lecture import Lecture

    lecture = Lecture(SimpleNamespace(get_port=lambda: 8123), None, "lecturer-token-1", {}, local_presenter=False,
                      gate=False)
    refused = lecture.presenter_response("presenter=lecturer-\udcfftoken")
    assert refused.status_code == 303 and refused.headers["Location"] == "/" and "Set-Cookie" not in refused.headers
    accepted = lecture.presenter_response("presenter=lecturer-token-1")
    assert accepted.headers["Set-Cookie"].startswith("fltve_lab_presenter_8123=lecturer-token-1;")

def test_a_broken_session_never_affects_another(planar6):
    lab = make_lab(planar6)
    try:
        async def scenario():
            broken, healthy = await ready_tab(base_url(lab)), await ready_tab(base_url(lab))
            await broken.update("λ (1/s)", 300.0)  # h = 3: FLTVE diverges and pauses
            await broken.update("Simulation", "Play")
            await healthy.update("Simulation", "Play")
            broken_engine = session_of(lab, broken).engine
            broken_engine.wait_for(lambda s: s.arms[0].failure is not None, timeout=15)
            assert await broken.until(lambda: "paused" in broken.markdown("FLTVE \\(18\\) paused"))
            healthy_engine = session_of(lab, healthy).engine
            snapshot = healthy_engine.wait_for(lambda s: s.time > 1.0, timeout=15)
            assert all(arm.failure is None for arm in snapshot.arms)
            assert snapshot.arms[0].error < 1e-3
            assert await healthy.until(lambda: healthy.sim_time() > 0.5)
            with pytest.raises(LookupError):
                healthy.markdown("paused: ")
            for tab in (broken, healthy):
                await tab.close()

        run(scenario())
    finally:
        lab.stop()


def test_the_hostile_trial_protections_hold_in_every_session(planar6):
    """tests/hostile_client.py's attacks, each connection a tab of its own session: every one
    is refused by the checks in front of that tab's own GUI, and a well-behaved tab (a session
    of its own) then finds its lab advancing and every control working."""
    from tests.hostile_client import attack, check_lab_works

    lab = make_lab(planar6)
    try:
        url = f"ws://127.0.0.1:{lab.port}/"
        sent = run(attack(url, seconds=2.0))
        assert sent["bad values"] > 0 and sent["internal fields"] > 0
        refusals = dict(lab.inputs.refusals)
        assert refusals.get("value", 0) >= sent["bad values"] // 2, refusals  # per-tab GUIs are checked
        assert refusals.get("field", 0) >= sent["internal fields"] // 2, refusals
        assert all(session.engine.running for session in lab.sessions.sessions())
        problems = run(check_lab_works(url))
        assert problems == []
    finally:
        lab.stop()

