"""Soak test of the lab: does it stay flat and on time for ten minutes with two browsers open?

Features:

* serves the whole lab (engine + display thread + hardened viser server) on 127.0.0.1 with
  ι = 0.001 s and the paper's h = 0.1 (λ = 100 1/s), playing at speed 1;
* keeps two headless Chromium clients (two browser processes, Debian's ``/usr/bin/chromium``
  driven by Playwright; never ``playwright install``) on the page for the whole run;
* every ``--every`` seconds samples this process's resident memory (``VmRSS`` from
  ``/proc/self/status``; psutil is not needed), the engine's tick-time percentiles (its own
  ring of the last 500 ticks), per-step wall times of both controllers, the simulated/wall
  ratio, the display refresh rate and the number of connected clients;
* checks that the engine and display threads are still alive at the end (a dead display thread
  freezes the page while the server still answers) and counts frames the display skipped;
* prints RSS at start and end, step-time p50/p95/p99, tick-time p50/p95/p99, sim/wall ratio
  and display rate, and exits 1 if a goal is missed (see :data:`GOALS`), 0 otherwise.

It stops by itself after ``--seconds`` (default 600) plus start-up and shutdown. All traffic
goes to 127.0.0.1: Chromium resolves every other host name to nothing.

Usage::

    python benchmarks/soak.py [--seconds 600] [--every 10] [--clients 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from _proc import rss_mb  # benchmarks/ is on sys.path when a script runs

from fltve_lab.lab.app import serve
from fltve_lab.lab.server import LabServer
from tests.headless import launch_chromium
from fltve_lab.lab.settings import LabSettings


GOALS = {
    "rss_growth_mb": 10.0,  # issue 5: memory flat over the run (bounded ring buffers)
    "sim_over_wall": 0.95,  # issue 3: keeps real time at ι = 0.001 s, speed 1
    "display_hz": 20.0,  # issue 3: the page refreshes at about 20-30 Hz
}
"""Pass marks: RSS growth below, sim/wall ratio and median display rate at least."""

_STEP_RING = 1 << 16  # per-controller step times kept between two samples (≈ 65 s at 1 kHz)


class StepTimer:
    """Times every ``controller.step`` of one arm into a preallocated ring (flat memory).

    It wraps the bound method on the instance; the engine thread is the only caller, so the
    ring has one writer. The sampler reads the rows written since its last read.
    """

    def __init__(self, controller) -> None:
        self._inner = controller.step
        self._times = np.zeros(_STEP_RING)
        self._count = 0
        self._read = 0
        clock = time.perf_counter

        def timed_step(target):
            started = clock()
            result = self._inner(target)
            self._times[self._count % _STEP_RING] = clock() - started
            self._count += 1
            return result

        controller.step = timed_step

    def take(self) -> np.ndarray:
        """Step times (s) recorded since the last call, oldest first (at most the ring)."""
        count = self._count
        new = min(count - self._read, _STEP_RING)
        indices = np.arange(count - new, count) % _STEP_RING
        self._read = count
        return self._times[indices].copy()


class Sample(NamedTuple):
    """One periodic reading (times since playing started)."""

    wall_s: float
    sim_s: float
    rss_mb: float
    step_p50_us: float
    step_p95_us: float
    step_p99_us: float
    tick_p50_ms: float
    tick_p95_ms: float
    tick_p99_ms: float
    window_ratio: float
    display_hz: float
    clients: int


@dataclass
class Histogram:
    """Log-spaced histogram of step times for whole-run percentiles in constant memory."""

    edges: np.ndarray = field(default_factory=lambda: np.logspace(-7, 0, 1401))  # 0.1 µs … 1 s
    counts: np.ndarray = field(default_factory=lambda: np.zeros(1402, dtype=np.int64))

    def add(self, values: np.ndarray) -> None:
        """Count ``values`` (seconds)."""
        np.add.at(self.counts, np.searchsorted(self.edges, values), 1)

    def percentile(self, q: float) -> float:
        """The ``q``-th percentile (seconds), at the upper edge of its bin (≈ 1.2 % wide)."""
        total = int(self.counts.sum())
        if total == 0:
            return math.nan
        index = int(np.searchsorted(np.cumsum(self.counts), math.ceil(q / 100 * total)))
        return float(self.edges[min(index, self.edges.size - 1)])


def load_average() -> float:
    """The machine's 1-minute load average (other work on a shared machine skews the figures)."""
    try:
        with open("/proc/loadavg") as loadavg:
            return float(loadavg.read().split()[0])
    except OSError:
        return math.nan


def _percentiles(values: np.ndarray, scale: float) -> tuple[float, float, float]:
    if values.size == 0:
        return (math.nan,) * 3
    return tuple(float(v) * scale for v in np.percentile(values, [50, 95, 99]))


def _clients(url: str, count: int, stop: threading.Event, ready: threading.Event, errors: list[str]) -> None:
    """Open ``count`` Chromium processes on the page and keep them there until ``stop``."""
    try:
        from playwright.sync_api import sync_playwright

        with sync_playwright() as playwright:
            browsers, pages = [], []
            try:
                for _ in range(count):
                    browser = launch_chromium(playwright)
                    browsers.append(browser)
                    page = browser.new_page(viewport={"width": 1280, "height": 800})
                    page.goto(url)
                    page.get_by_role("button", name="Play", exact=True).wait_for(timeout=120_000)
                    pages.append(page)
                ready.set()
                while not stop.is_set():
                    if pages:
                        pages[0].wait_for_timeout(500)  # serves Playwright's event loop; bounded by stop
                    else:
                        stop.wait(0.5)
            finally:
                for browser in browsers:
                    browser.close()
    except Exception as error:  # report, never hang the soak: the main thread checks the clients
        errors.append(f"{type(error).__name__}: {error}")
        ready.set()


def _sample(lab: LabServer, timers: list[StepTimer], histogram: Histogram, wall0: float, sim0: float) -> Sample:
    steps = np.concatenate([timer.take() for timer in timers])
    histogram.add(steps)
    snapshot = lab.engine.latest
    ticks = lab.engine.pacer.tick_ms  # the engine's last 500 ticks (≈ 10 s when playing)
    return Sample(
        wall_s=time.perf_counter() - wall0,
        sim_s=snapshot.time - sim0,
        rss_mb=rss_mb(),
        step_p50_us=(p := _percentiles(steps, 1e6))[0],
        step_p95_us=p[1],
        step_p99_us=p[2],
        tick_p50_ms=(t := _percentiles(ticks, 1.0))[0],
        tick_p95_ms=t[1],
        tick_p99_ms=t[2],
        window_ratio=snapshot.stats.ratio,
        display_hz=lab.display_rate(),
        clients=len(lab.server.get_clients()),
    )


def run(seconds: float, every: float, clients: int, robot: str, dt: float) -> dict:
    """Soak the lab; returns the figures and the goal verdicts."""
    settings = LabSettings(dt=dt, lam=0.1 / dt, speed=1.0)
    lab = serve(robot, port=0, block=False, shared=True, draw="server", settings=settings)
    stop, ready = threading.Event(), threading.Event()
    errors: list[str] = []
    browser = threading.Thread(target=_clients, args=(lab.url, clients, stop, ready, errors), daemon=True)
    samples: list[Sample] = []
    try:
        browser.start()
        ready.wait(300)
        if errors:
            raise RuntimeError(f"the Chromium clients failed to start: {errors[0]}")
        # Wrap before Play, while the engine thread sleeps paused: it is the only caller after.
        timers = [StepTimer(arm.controller) for arm in lab.engine.runtime.arms]
        histogram = Histogram()
        lab.engine.play()
        start = lab.engine.wait_for(lambda s: s.playing, timeout=10)
        wall0, sim0 = time.perf_counter(), start.time
        rss0, load0, cpu0 = rss_mb(), load_average(), time.process_time()
        deadline = wall0 + seconds
        while (now := time.perf_counter()) < deadline:
            time.sleep(min(every, deadline - now))
            samples.append(_sample(lab, timers, histogram, wall0, sim0))
            s = samples[-1]
            print(f"[{s.wall_s:6.0f} s] sim {s.sim_s:7.1f} s  RSS {s.rss_mb:6.1f} MB  step p50/p95/p99 "
                  f"{s.step_p50_us:.0f}/{s.step_p95_us:.0f}/{s.step_p99_us:.0f} µs  tick p50/p95/p99 "
                  f"{s.tick_p50_ms:.1f}/{s.tick_p95_ms:.1f}/{s.tick_p99_ms:.1f} ms  ×{s.window_ratio:.3f}  "
                  f"display {s.display_hz:.1f} Hz  clients {s.clients}", flush=True)
        snapshot = lab.engine.latest
        wall = time.perf_counter() - wall0
        rss1, load1, cpu = rss_mb(), load_average(), time.process_time() - cpu0
        engine_alive = lab.engine.running
        display_alive = lab.display_running
        display_errors, last_display_error = lab.display_errors, lab.last_display_error
        failures = [arm.failure for arm in snapshot.arms if arm.failure]
        lab.engine.pause()
    finally:
        stop.set()
        browser.join(60)
        lab.stop()

    display = [s.display_hz for s in samples]
    figures = {
        "robot": robot,
        "dt_s": dt,
        "h": settings.gain,
        "clients": clients,
        "wall_s": round(wall, 1),
        "sim_s": round(snapshot.time - sim0, 2),
        "sim_over_wall": round((snapshot.time - sim0) / wall, 4),
        "sim_skipped_s": round(snapshot.stats.dropped_s, 3),
        "rss_mb_start": round(rss0, 1),
        "rss_mb_end": round(rss1, 1),
        "rss_mb_max": round(max([rss0, rss1, *(s.rss_mb for s in samples)]), 1),
        "rss_growth_mb": round(rss1 - rss0, 1),
        "rss_growth_after_first_minute_mb": round(rss1 - next((s.rss_mb for s in samples if s.wall_s >= 60), rss0), 1),
        "step_p50_us": round(histogram.percentile(50) * 1e6, 1),
        "step_p95_us": round(histogram.percentile(95) * 1e6, 1),
        "step_p99_us": round(histogram.percentile(99) * 1e6, 1),
        "steps_timed": int(histogram.counts.sum()),
        "tick_p50_ms": round(float(np.median([s.tick_p50_ms for s in samples])), 2),
        "tick_p95_ms_worst_window": round(max(s.tick_p95_ms for s in samples), 2),
        "tick_p99_ms_worst_window": round(max(s.tick_p99_ms for s in samples), 2),
        "display_hz_median": round(float(np.median(display)), 1),
        "display_hz_min": round(min(display), 1),
        "clients_min": min(s.clients for s in samples),
        "lab_process_cpu_percent": round(100 * cpu / wall, 1),
        "load_average_start_end": [load0, load1],
        "cpus": os.cpu_count(),
        "engine_alive": engine_alive,
        "display_thread_alive": display_alive,
        "display_frames_skipped": display_errors,
        "last_display_error": last_display_error,
        "failures": failures,
        "client_errors": errors,
    }
    figures["goals"] = {
        f"RSS growth < {GOALS['rss_growth_mb']:g} MB": figures["rss_growth_mb"] < GOALS["rss_growth_mb"],
        f"sim/wall >= {GOALS['sim_over_wall']:g}": figures["sim_over_wall"] >= GOALS["sim_over_wall"],
        f"display >= {GOALS['display_hz']:g} Hz (median)": figures["display_hz_median"] >= GOALS["display_hz"],
        f"{clients} clients connected throughout": figures["clients_min"] >= clients and not errors,
        "engine alive, no controller paused": engine_alive and not failures,
        "display thread alive (page never froze)": display_alive and min(display) > 0,
    }
    return figures


def main() -> int:
    """Parse the command line, soak, print the figures; 0 if every goal is met, else 1."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=600.0, help="wall seconds to play (default: %(default)s)")
    parser.add_argument("--every", type=float, default=10.0, help="sampling period, s (default: %(default)s)")
    parser.add_argument("--clients", type=int, default=2, help="headless Chromium clients (default: %(default)s)")
    parser.add_argument("--dt", type=float, default=0.001, help="sampling gap ι, s (default: %(default)s)")
    parser.add_argument("--robot", default="planar6")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object at the end")
    args = parser.parse_args()
    if not (args.seconds > 0 and args.every > 0 and args.clients >= 0):
        parser.error("--seconds and --every must be positive, --clients at least 0")

    figures = run(args.seconds, args.every, args.clients, args.robot, args.dt)
    if args.json:
        print(json.dumps(figures))
    else:
        for key, value in figures.items():
            if key != "goals":
                print(f"{key:>34}: {value}")
        for goal, met in figures["goals"].items():
            print(f"{'met   ' if met else 'MISSED'}  {goal}")
    return 0 if all(figures["goals"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
