"""deploy/haproxy.cfg: two lab processes behind Debian's HAProxy on loopback; 20 tabs (each its
own browser, so its own cookie jar) are spread over both by the stickiness cookie, and each
keeps its session across a reload (its own λ and its clock come back).

HAProxy must be installed (``apt-get install haproxy``; the README's test set-up does it); the
test installs nothing and fails with that hint if it is missing.
"""

from __future__ import annotations

import asyncio
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from tests.wire import http_get, open_tab

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "deploy" / "haproxy.cfg"
TABS = 20


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def wait_port(port: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"nothing listens on port {port}")


def wait_lab(port: int, timeout: float = 60.0) -> None:
    """Wait until the lab on ``port`` routes pages: ``GET /`` answers 303 to a fresh session.

    A lab listens (viser binds its port) a moment before its routing is in place; a page fetched
    in between would be viser's bare page at ``/``, a tab without a session id in its URL.
    """
    wait_port(port, timeout)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if http_get(f"http://127.0.0.1:{port}", "/")[0] == 303:
                return
        except OSError:
            pass
        time.sleep(0.1)
    raise TimeoutError(f"the lab on port {port} does not route pages yet")


@pytest.fixture
def two_labs_behind_haproxy():
    haproxy = shutil.which("haproxy") or ("/usr/sbin/haproxy" if os.path.exists("/usr/sbin/haproxy") else None)
    if haproxy is None:
        pytest.fail("haproxy is not installed: apt-get install haproxy (the README's test set-up installs it)")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    processes = []
    ports = [free_port(), free_port()]
    try:
        for port in ports:
            processes.append(subprocess.Popen(
                [sys.executable, "-m", "fltve_lab.cli", "serve", "--port", str(port), "--max-sessions", "15"],
                env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        for port in ports:  # HAProxy's health check must find both up from its start
            wait_lab(port)
        proxy_port = free_port()
        proxy_env = dict(env, FLTVE_PROXY_BIND=f"127.0.0.1:{proxy_port}", FLTVE_LAB_1=f"127.0.0.1:{ports[0]}",
                         FLTVE_LAB_2=f"127.0.0.1:{ports[1]}")
        processes.append(subprocess.Popen([haproxy, "-db", "-f", str(CONFIG)], env=proxy_env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        wait_port(proxy_port)
        yield f"http://127.0.0.1:{proxy_port}"
    finally:
        for process in processes:
            try:
                os.killpg(process.pid, signal.SIGINT)
            except ProcessLookupError:
                pass
        for process in processes:
            try:
                process.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)


def test_twenty_tabs_are_spread_over_two_labs_and_keep_their_sessions(two_labs_behind_haproxy):
    base = two_labs_behind_haproxy

    async def scenario():
        tabs = [open_tab(base) for _ in range(TABS)]  # each a fresh browser: no cookie yet
        backends = Counter(tab.cookies.get("FLTVE_LAB") for tab in tabs)
        assert set(backends) == {"lab1", "lab2"} and backends["lab1"] == backends["lab2"] == TABS // 2, backends
        assert len({tab.session_id for tab in tabs}) == TABS
        lams = [1.0 + 0.5 * i for i in range(TABS)]
        for tab in tabs:
            await tab.connect()
        await asyncio.gather(*(tab.until(lambda tab=tab: tab.find("Joints shown") is not None, 90) for tab in tabs))
        for tab, lam in zip(tabs, lams):
            await tab.update("λ (1/s)", lam)
            await tab.update("Simulation", "Play")
        await asyncio.gather(*(tab.until(lambda tab=tab: tab.sim_time() > 0.5, 60) for tab in tabs))
        before = [tab.sim_time() for tab in tabs]
        for tab in tabs:
            await tab.close()
        # Reload every tab: same browser cookie, same page path, through the proxy again.
        again = [open_tab(base, tab.path, tab.cookies) for tab in tabs]
        for tab in again:
            await tab.connect()
        await asyncio.gather(*(tab.until(lambda tab=tab: tab.find("Joints shown") is not None, 90) for tab in again))
        for tab, old, lam, t in zip(again, tabs, lams, before):
            assert tab.session_id == old.session_id
            assert await tab.until(lambda tab=tab, lam=lam: tab.find("λ (1/s)").value == lam, 30), \
                f"tab {old.session_id[:6]} lost its λ = {lam}"
            assert await tab.until(lambda tab=tab, t=t: tab.sim_time() >= t, 30), "its clock came back"
            match = re.search(rf"h = λι = {lam:g} × 0.01", tab.markdown("h = λι"))
            assert match is not None
        for tab in again:
            await tab.close()

    asyncio.run(scenario())
