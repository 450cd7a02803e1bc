"""Real-time pacing of one engine: how many steps a tick owes, and whether it keeps up.

Every tick (about 50 Hz) an engine owes ``speed × Δwall / ι`` steps and runs them in one
batch, but stops stepping after :data:`STEP_BUDGET` of the tick so the GIL is left to the web
server and the display. Debt beyond :data:`MAX_LAG_S` of wall time is dropped rather than
caught up in a burst, and the measured ratio of simulated to wall time says honestly whether
the engine keeps up ("behind real time" in the page).

All of it reads one injected wall clock (seconds), so a test drives the pacing with a clock of
its own and never depends on how fast the machine is.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

from fltve_lab.lab.snapshot import RealTimeStats

__all__ = ["Pacer", "TICK_S", "STEP_BUDGET", "MAX_LAG_S", "PUBLISH_MIN_S", "PUBLISH_MAX_S", "HISTORY_PERIOD_S",
           "MANY", "tick_period"]

TICK_S = 0.02
"""Engine tick (s): steps are batched per tick; parameters apply at tick boundaries."""

STEP_BUDGET = 0.7
"""Fraction of a tick the engine may spend stepping; the rest is left to the server."""

MAX_LAG_S = 0.25
"""Wall-time debt (s) beyond which owed steps are dropped instead of caught up."""

PUBLISH_MIN_S = 0.04
"""While playing, snapshots are at least this far apart (s): the display's period (25 Hz)."""

PUBLISH_MAX_S = 0.25
"""... and at most this far apart even when no display takes them (tests, headless use)."""

MANY = 8
"""From this many sessions on, each engine ticks every 2 × :data:`TICK_S` (40 ms) instead of
every :data:`TICK_S` (:func:`tick_period`)."""

HISTORY_PERIOD_S = 0.2
"""While playing, a snapshot's decimated history (the charts' and traces' data) and the worst
margin / drift folds are rebuilt at most this often (5 Hz, the display's slow layer); the
snapshots in between carry the last history and fresh arm states. A paused engine, a change
or a Step rebuilds them every time."""

_RATE_WINDOW_S = 2.0


def tick_period(engines: int) -> float:
    """Seconds between two ticks of a playing engine when ``engines`` sessions run at once.

    :data:`TICK_S` for a few sessions; from :data:`MANY` on twice that (twice the steps per
    tick): each tick has a fixed cost (waking the thread, taking the GIL from the others,
    reading the requests), which a classroom pays thirty times over; a snapshot per 40 ms is
    still the display's 25 Hz. Measured with 30 sessions (README "Capacity"): the engines'
    CPU fell from 0.42 to 0.29 cores.
    """
    return TICK_S if engines < MANY else 2 * TICK_S


class Pacer:
    """The step debt, the simulated/wall-time ratio and the tick durations of one engine, on the
    wall clock ``clock`` (s, injectable for tests); touched by the thread that ticks the engine only.

    Attributes:
        playing: Whether the last tick advanced simulated time.
        dropped_s: Simulated seconds skipped since the last restart because the engine could
            not keep up.
        published_at: Wall time of the last published snapshot.
        taken: Whether a display took the last snapshot (then the next may come sooner).
    """

    def __init__(self, clock: Callable[[], float]):
        self.clock = clock
        self.playing = False
        self.dropped_s = 0.0
        self.published_at = -math.inf
        self.taken = True
        self._last_wall = clock()
        self._debt = 0.0
        self._rate_window: deque[tuple[float, float, int]] = deque()
        self._tick_ms: deque[float] = deque(maxlen=500)
        self._tick_stats: tuple[float, float] = (math.nan, math.nan)
        self._tick_stats_at = -math.inf

    @property
    def tick_ms(self) -> np.ndarray:
        """Wall time (ms) of the last ≤ 500 playing ticks, oldest first."""
        return np.array(self._tick_ms)

    def restart(self) -> None:
        """A restart from q(t₀): nothing dropped yet, no rate measured yet."""
        self.dropped_s = 0.0
        self._rate_window.clear()

    def clear_rate(self) -> None:
        """Forget the measured rate (the speed changed: the old window would mislead)."""
        self._rate_window.clear()

    def owed(self, now: float, speed: float, dt: float) -> int:
        """Whole steps owed at wall time ``now`` by a playing engine at ``speed`` × real time, ι = ``dt``.

        The first playing tick after a pause owes nothing for the time spent paused.
        """
        if not self.playing:
            self._last_wall, self._debt = now, 0.0
            self._rate_window.clear()
        self._debt += speed * (now - self._last_wall) / dt
        return int(self._debt)

    def paid(self, done: int, now: float, speed: float, dt: float, step: int) -> None:
        """``done`` of the owed steps ran (the engine is now at ``step``): drop debt beyond
        :data:`MAX_LAG_S` (skip ahead rather than burst, and say so) and note the rate."""
        self._debt -= done
        cap = speed * MAX_LAG_S / dt
        if self._debt > cap:
            self.dropped_s += (self._debt - cap) * dt
            self._debt = cap
        window = self._rate_window
        window.append((now, step * dt, step))
        while len(window) > 2 and now - window[0][0] > _RATE_WINDOW_S:
            window.popleft()

    def end_tick(self, started: float, playing: bool) -> None:
        """The tick that began at ``started`` is over; ``playing`` is what it did."""
        self._last_wall, self.playing = started, playing

    def worked(self, seconds: float) -> None:
        """A tick took ``seconds`` of wall time (the page's tick percentiles, while playing)."""
        if self.playing:
            self._tick_ms.append(seconds * 1e3)

    def publish_due(self, now: float) -> bool:
        """Whether a playing engine should publish a snapshot at ``now``: one per display period
        at most (sooner when the display has taken the last one), at least every PUBLISH_MAX_S."""
        since = now - self.published_at
        # A tenth of a tick early is on time: ticks 40 ms apart (tick_period) publish every tick.
        return since >= PUBLISH_MAX_S or (self.taken and since >= PUBLISH_MIN_S - 0.1 * TICK_S)

    def behind(self, speed: float, dt: float) -> bool:
        """Whether the engine owes more than one tick of steps (it is not keeping up)."""
        return self.playing and self._debt * dt > speed * TICK_S * 1.5

    def stats(self, playing: bool, speed: float, alive: bool) -> RealTimeStats:
        """The page's real-time readout: ratio over the last ~2 s, steps/s, tick percentiles, for the
        requested ``speed`` (× real time); ``alive``: whether any controller can still step."""
        window = self._rate_window
        ratio, steps_per_s = math.nan, 0.0
        if playing and len(window) >= 2 and window[-1][0] > window[0][0]:
            span = window[-1][0] - window[0][0]
            ratio = (window[-1][1] - window[0][1]) / (speed * span)
            steps_per_s = (window[-1][2] - window[0][2]) / span
        now = self.clock()
        if now - self._tick_stats_at >= 1.0 or not playing:
            ticks = self.tick_ms  # percentiles of 500 ticks: once a second is enough
            self._tick_stats = ((float(np.median(ticks)), float(np.percentile(ticks, 95))) if ticks.size
                                else (math.nan, math.nan))
            self._tick_stats_at = now
        behind = bool(playing and alive and len(window) >= 2
                      and window[-1][0] - window[0][0] >= 0.5 and ratio < 0.95)
        return RealTimeStats(
            ratio=ratio,
            behind=behind,
            steps_per_s=steps_per_s,
            tick_median_ms=self._tick_stats[0],
            tick_p95_ms=self._tick_stats[1],
            dropped_s=self.dropped_s,
        )
