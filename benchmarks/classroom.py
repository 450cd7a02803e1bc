"""Capacity of one lab process for a classroom: N sessions playing at once.

    python benchmarks/classroom.py --sessions 30 --seconds 60 [--json] [--processes 2]

Starts ``fltve-lab serve`` in its own process, then N tabs that speak viser's websocket
protocol as its browser client does (``tests/wire.py``: GET ``/``, follow the redirect to the
tab's session, open its websocket, report a camera; no rendering), each pressing Play in its
own session at ι = 0.01 s, plus one real headless Chromium tab (also playing). Over the
measured window it reports, per session, the simulated/wall-time ratio (from the t of the
status lines the tab received) and the frames per second received, and for the server process
its CPU (share of one core) and RSS per session (above the process with no session), plus the
machine's load average (other work on the machine shows there), and what the benchmark itself
costs: its own process (the N protocol tabs: zstd + msgpack of each window's metadata, the
binary chart arrays are never decoded) and the Chromium tab with Playwright's driver. A frame
is a new status line ("t = … s"): the lab sends it in the same websocket window as the arms'
joint frames, every display frame; charts, traces and readouts follow at ≤ 5 Hz (README
"Capacity"). ``--processes 2`` runs two lab
processes behind ``deploy/haproxy.cfg`` (HAProxy installed) and sums their CPU and RSS. The goal (issue 12, on this
2-core machine): 30 sessions, every one ≥ 0.98 of real time and ≥ 10 frames/s, < 25 MB each.
Exit status 1 if a goal is missed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.wire import open_tab  # noqa: E402

GOAL_RATIO, GOAL_FPS, GOAL_MB = 0.98, 10.0, 25.0


def _proc(pid: int) -> tuple[float, float]:
    """(CPU seconds, RSS MB) of process ``pid``."""
    with open(f"/proc/{pid}/stat") as stat:
        fields = stat.read().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    cpu = (int(fields[11]) + int(fields[12])) / ticks
    with open(f"/proc/{pid}/status") as status:
        rss = next(int(line.split()[1]) / 1024 for line in status if line.startswith("VmRSS:"))
    return cpu, rss


def _descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (children, their children …)."""
    found, todo = [], [pid]
    while todo:
        parent = todo.pop()
        kids = []
        try:
            for task in os.listdir(f"/proc/{parent}/task"):  # a child belongs to the thread that started it
                with open(f"/proc/{parent}/task/{task}/children") as children:
                    kids += [int(kid) for kid in children.read().split()]
        except OSError:
            pass
        found += kids
        todo += kids
    return found


def _cpu_of(pids: list[int]) -> float:
    """CPU seconds of the processes ``pids`` (those that still exist)."""
    total = 0.0
    for pid in pids:
        try:
            total += _proc(pid)[0]
        except (OSError, StopIteration):
            pass
    return total


def free_port() -> int:
    import socket

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def start_proxy(backends: list[str]) -> tuple[subprocess.Popen, str]:
    """deploy/haproxy.cfg in front of two lab processes (``--processes 2``)."""
    import shutil

    haproxy = shutil.which("haproxy") or "/usr/sbin/haproxy"
    port = free_port()
    env = dict(os.environ, FLTVE_PROXY_BIND=f"127.0.0.1:{port}", FLTVE_LAB_1=backends[0].split("//")[1],
               FLTVE_LAB_2=backends[1].split("//")[1])
    process = subprocess.Popen([haproxy, "-db", "-f", str(ROOT / "deploy" / "haproxy.cfg")], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    time.sleep(1.0)
    return process, f"http://127.0.0.1:{port}"


def start_server(max_sessions: int) -> tuple[subprocess.Popen, str]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    command = [sys.executable, "-c",
               "import sys; from fltve_lab.lab.app import serve; "
               f"serve(port=0, max_sessions={max_sessions})"]
    process = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                               start_new_session=True)
    assert process.stdout is not None
    for line in process.stdout:
        match = re.search(r"the lab is at (http://\S+)", line)
        if match:
            threading.Thread(target=lambda: [None for _ in process.stdout], daemon=True).start()
            return process, match.group(1).rstrip("/")
    raise RuntimeError("the server did not print its URL")


def browser_tab(url: str, stop: threading.Event, result: dict) -> None:
    """One real headless Chromium tab playing its own session until ``stop``."""
    from playwright.sync_api import sync_playwright

    from tests.headless import launch_chromium

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(url + "/")
        page.get_by_role("button", name="Play").click(timeout=60_000)
        result["path"] = page.url
        stop.wait()
        text = page.get_by_text(re.compile(r"^t = [0-9.]+ s")).first.inner_text(timeout=10_000)
        result["status"] = text
        browser.close()


async def classroom(url: str, sessions: int, seconds: float, pids: list[int], idle_rss: float) -> dict:
    tabs = [open_tab(url) for _ in range(sessions)]  # each a fresh browser (own cookie jar)
    for tab in tabs:
        await tab.connect()
    await asyncio.gather(*(tab.until(lambda tab=tab: tab.find("Joints shown") is not None, 120) for tab in tabs))
    for tab in tabs:
        await tab.update("ι (sampling gap, s)", "0.01")
        await tab.update("Simulation", "Play")
    warm = 5.0
    await asyncio.gather(*(tab.pump(warm) for tab in tabs))
    for tab in tabs:
        tab.frames.clear()
        tab.sim_times.clear()
    cpu0 = sum(_proc(pid)[0] for pid in pids)
    # The browser: every process below this one that is not a lab (Playwright's driver, Chromium).
    labs = set(pids) | {kid for pid in pids for kid in _descendants(pid)}
    browser = [pid for pid in _descendants(os.getpid()) if pid not in labs]
    browser0, own0 = _cpu_of(browser), time.process_time()
    wall0 = time.monotonic()
    load0 = os.getloadavg()[0]
    await asyncio.gather(*(tab.pump(seconds) for tab in tabs))
    wall = time.monotonic() - wall0
    cpu1 = sum(_proc(pid)[0] for pid in pids)
    own1, browser1 = time.process_time(), _cpu_of(browser)
    rss = sum(_proc(pid)[1] for pid in pids)
    rows = []
    for tab in tabs:
        if len(tab.frames) >= 2:
            span = tab.frames[-1] - tab.frames[0]
            ratio = (tab.sim_times[-1] - tab.sim_times[0]) / span if span > 0 else float("nan")
            fps = (len(tab.frames) - 1) / span if span > 0 else 0.0
        else:
            ratio, fps = float("nan"), 0.0
        rows.append({"session": tab.session_id[:8], "ratio": ratio, "fps": fps})
    for tab in tabs:
        await tab.close()
    return {
        "sessions": sessions,
        "seconds": wall,
        "per_session": rows,
        "ratio_min": min(r["ratio"] for r in rows),
        "ratio_median": statistics.median(r["ratio"] for r in rows),
        "fps_min": min(r["fps"] for r in rows),
        "fps_median": statistics.median(r["fps"] for r in rows),
        "server_cpu_cores": (cpu1 - cpu0) / wall,
        "clients_cpu_cores": (own1 - own0) / wall,
        "browser_cpu_cores": (browser1 - browser0) / wall,
        "server_rss_mb": rss,
        "idle_rss_mb": idle_rss,
        "rss_per_session_mb": (rss - idle_rss) / (sessions + 1),
        "load_average_1min": [load0, os.getloadavg()[0]],
        "cpus": os.cpu_count(),
        "processes": len(pids),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sessions", type=int, default=30)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--no-browser", action="store_true", help="leave out the Chromium tab")
    parser.add_argument("--processes", type=int, choices=(1, 2), default=1,
                        help="lab processes; 2 puts them behind deploy/haproxy.cfg (one core each)")
    args = parser.parse_args(argv)
    servers = [start_server(args.sessions + 2) for _ in range(args.processes)]
    processes = [process for process, _ in servers]
    proxy = None
    url = servers[0][1]
    if args.processes == 2:
        proxy, url = start_proxy([server_url for _, server_url in servers])
    stop = threading.Event()
    browser: dict = {}
    try:
        time.sleep(2.0)
        idle_rss = sum(_proc(process.pid)[1] for process in processes)
        thread = None
        if not args.no_browser:
            thread = threading.Thread(target=browser_tab, args=(url, stop, browser), daemon=True)
            thread.start()
        result = asyncio.run(classroom(url, args.sessions, args.seconds, [p.pid for p in processes], idle_rss))
        stop.set()
        if thread is not None:
            thread.join(60)
        result["browser"] = browser
    finally:
        stop.set()
        for process in processes + ([proxy] if proxy is not None else []):
            os.killpg(process.pid, 2)
            process.wait(30)
    met = (result["ratio_min"] >= GOAL_RATIO and result["fps_min"] >= GOAL_FPS
           and result["rss_per_session_mb"] < GOAL_MB)
    result["goals_met"] = met
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['sessions']} sessions + 1 Chromium tab, {result['seconds']:.0f} s, "
              f"{args.processes} lab process(es), "
              f"load average {result['load_average_1min'][0]:.1f} → {result['load_average_1min'][1]:.1f} on {result['cpus']} CPUs")
        print(f"sim/wall ratio: min {result['ratio_min']:.4f}, median {result['ratio_median']:.4f} (goal ≥ {GOAL_RATIO})")
        print(f"frames/s received: min {result['fps_min']:.1f}, median {result['fps_median']:.1f} (goal ≥ {GOAL_FPS})")
        print(f"lab process(es): {result['server_cpu_cores']:.2f} cores, RSS {result['server_rss_mb']:.0f} MB "
              f"({result['idle_rss_mb']:.0f} MB without sessions, {result['rss_per_session_mb']:.1f} MB per session; "
              f"goal < {GOAL_MB})")
        print(f"benchmark's own tabs (this process): {result['clients_cpu_cores']:.2f} cores; "
              f"the Chromium tab (with Playwright's driver): {result['browser_cpu_cores']:.2f} cores")
        print(f"browser tab: {browser.get('status', 'no status read')!r}")
        print("goals met" if met else "GOALS MISSED")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
