"""Does the lab keep real time? Runs the whole lab (engine + display thread + viser server).

Features:

* plays the paper's experiment at ι = 0.001 s, playback speed 1, for ``--seconds`` wall seconds;
* prints the simulated/wall time ratio, engine tick work (median, p95), steps per second,
  simulated time skipped, and the display refresh rate actually achieved;
* the resident memory at the start and the end of playing (flat: bounded ring buffers);
* ``--browser`` also keeps a headless Chromium tab open on the page during the run (software
  WebGL: a heavy, honest extra load on a small machine).

Usage::

    python benchmarks/lab_realtime.py [--seconds 20] [--dt 0.001] [--speed 1] [--browser]
"""

from __future__ import annotations

import argparse
import json
import threading
import time

import numpy as np

from _proc import rss_mb  # benchmarks/ is on sys.path when a script runs

from fltve_lab.lab.app import serve
from fltve_lab.lab.settings import LabSettings


def _open_browser(url: str, stop: threading.Event, ready: threading.Event) -> None:
    from playwright.sync_api import sync_playwright

    from tests.headless import launch_chromium

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(url)
        page.get_by_role("button", name="Play", exact=True).wait_for(timeout=60_000)
        ready.set()
        while not stop.is_set():
            page.wait_for_timeout(200)
        browser.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="wall seconds to play")
    parser.add_argument("--dt", type=float, default=0.001, help="sampling gap ι in seconds")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (sim s per wall s)")
    parser.add_argument("--robot", default="planar6")
    parser.add_argument("--browser", action="store_true", help="keep a headless Chromium tab on the page")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args()

    lab = serve(args.robot, port=0, block=False, shared=True, draw="server", settings=LabSettings(dt=args.dt, lam=0.1 / args.dt, speed=args.speed))
    stop, ready = threading.Event(), threading.Event()
    browser = None
    if args.browser:
        browser = threading.Thread(target=_open_browser, args=(lab.url, stop, ready), daemon=True)
        browser.start()
        ready.wait(120)
    try:
        samples = []
        rss0 = rss_mb()
        cpu0 = time.process_time()
        wall0 = time.perf_counter()
        lab.engine.play()
        start = lab.engine.wait_for(lambda s: s.playing, timeout=5)
        while time.perf_counter() - wall0 < args.seconds:
            time.sleep(1.0)
            samples.append(lab.display_rate())
        snapshot = lab.engine.latest
        wall = time.perf_counter() - wall0
        cpu = time.process_time() - cpu0
        rss1 = rss_mb()
        lab.engine.pause()
    finally:
        stop.set()
        if browser is not None:
            browser.join(30)
        lab.stop()

    stats = snapshot.stats
    figures = {
        "robot": args.robot,
        "dt_s": args.dt,
        "speed": args.speed,
        "browser": args.browser,
        "wall_s": round(wall, 3),
        "sim_s": round(snapshot.time - start.time, 3),
        "sim_over_wall": round((snapshot.time - start.time) / (args.speed * wall), 4),
        "window_ratio": round(stats.ratio, 4),
        "behind": stats.behind,
        "steps_per_s": round(stats.steps_per_s, 1),
        "tick_median_ms": round(stats.tick_median_ms, 3),
        "tick_p95_ms": round(stats.tick_p95_ms, 3),
        "sim_skipped_s": round(stats.dropped_s, 3),
        "display_hz_median": round(float(np.median(samples[1:] or samples)), 2),
        "process_cpu_percent": round(100 * cpu / wall, 1),
        "fltve_error_m": snapshot.arms[0].error,
        "rss_mb_start": round(rss0, 1),
        "rss_mb_end": round(rss1, 1),
    }
    if args.json:
        print(json.dumps(figures))
        return
    for key, value in figures.items():
        print(f"{key:>20}: {value}")


if __name__ == "__main__":
    main()
