"""One thread that ticks every session's engine in turn (the classroom's engine design).

Each :class:`~fltve_lab.lab.engine.LabEngine` can run its own thread (:meth:`LabEngine.start`),
which is what the lab does by default. Thirty sessions are then thirty threads each waking 50
times a second to fight for the GIL; a :class:`Stepper` instead owns one thread that calls
:meth:`LabEngine.tick` on every engine that is due, round-robin, and sleeps until the next
one is due (a paused engine is never due until a request wakes it). Pacing stays per engine
(each owes ``speed × Δwall / ι`` steps since its own last tick), so a late tick catches up
its steps instead of losing simulated time. ``benchmarks/classroom.py --engine stepper``
measures it against the default: on this shared 2-core machine, under other jobs' load, thirty
threads got more CPU and kept real time better than the one stepper (README "Sessions"), so
the lab uses ``LabServer(engine_threads=False)`` only when asked.

The stepper's load (the share of wall time spent ticking over the last second) and whether
any engine is behind real time tell the display when to give way: the simulation has
priority over the page.
"""

from __future__ import annotations

import math
import threading
import time as _time
from collections import deque
from collections.abc import Callable

from fltve_lab.lab.engine import LabEngine
from fltve_lab.lab.pacing import MANY, TICK_S

__all__ = ["Stepper"]

_LOAD_WINDOW_S = 1.0


class _StepperWake:
    """Stands in for an engine's wake event: a request makes the engine due at once."""

    def __init__(self, stepper: "Stepper", engine: LabEngine):
        self._stepper = stepper
        self._engine = engine

    def set(self) -> None:
        self._stepper._make_due(self._engine)

    def clear(self) -> None:  # the stepper's own event is cleared by its loop
        pass

    def wait(self, timeout: float | None = None) -> bool:  # never waited on: the stepper sleeps
        return False


class Stepper:
    """Ticks many engines from one thread.

    Args:
        clock: Monotonic wall clock in seconds (the engines' own clocks pace the simulation).
        name: Thread name.

    Attributes:
        ticks: Engine ticks run so far.
    """

    def __init__(self, clock: Callable[[], float] = _time.perf_counter, name: str = "fltve-lab-stepper"):
        self._clock = clock
        self._name = name
        self._lock = threading.Lock()
        self._due: dict[LabEngine, float] = {}
        self._order: list[LabEngine] = []
        self._event = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._busy: deque[tuple[float, float]] = deque()
        self.ticks = 0

    def start(self) -> "Stepper":
        """Start the thread (idempotent); returns self."""
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
                self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the thread; the engines keep their state (and stop being ticked)."""
        self._stop.set()
        self._event.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        """Whether the thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def add(self, engine: LabEngine) -> None:
        """Tick ``engine`` from now on (it must not run its own thread)."""
        if engine._thread is not None:
            raise RuntimeError("this engine already runs its own thread")
        engine._wake = _StepperWake(self, engine)
        engine._driver = self
        with self._lock:
            self._due[engine] = -math.inf
            self._order.append(engine)
        self._event.set()

    def remove(self, engine: LabEngine) -> None:
        """Stop ticking ``engine`` (its session closed); waits for a tick in progress."""
        with self._lock:
            self._due.pop(engine, None)
            if engine in self._order:
                self._order.remove(engine)
        with engine._ticking:
            pass  # a tick in progress on the stepper's thread has finished

    @property
    def engines(self) -> int:
        """How many engines are ticked."""
        with self._lock:
            return len(self._order)

    @staticmethod
    def _period(engines: int) -> float:
        """Seconds between two ticks of a playing engine: the engine's own 20 ms for a few
        sessions, 40 ms from :data:`MANY` on (twice the steps per tick: each tick has a fixed
        cost, and a classroom pays it 30 times over; the display shows 25 Hz at most anyway)."""
        return 0.0 if engines < MANY else 2 * TICK_S - 0.005

    def _make_due(self, engine: LabEngine) -> None:
        with self._lock:
            if engine in self._due:
                self._due[engine] = -math.inf
        self._event.set()

    def load(self) -> float:
        """Share of wall time the thread spent ticking over the last second (0–1)."""
        now = self._clock()
        with self._lock:
            while self._busy and now - self._busy[0][0] > _LOAD_WINDOW_S:
                self._busy.popleft()
            busy = sum(work for _, work in self._busy)
        return min(1.0, busy / _LOAD_WINDOW_S)

    def behind(self) -> bool:
        """Whether any engine owes more than a tick of steps (the display then gives way)."""
        with self._lock:
            engines = list(self._order)
        return any(engine.behind for engine in engines)

    def _run(self) -> None:
        start = 0
        while not self._stop.is_set():
            self._event.clear()  # before the pass: a request during it makes the wait return at once
            with self._lock:
                order = list(self._order)
            # Rotate where each pass starts, so a saturated pass does not always serve the
            # same engines first.
            if order:
                start = (start + 1) % len(order)
                order = order[start:] + order[:start]
            began = self._clock()
            for engine in order:
                now = self._clock()
                with self._lock:
                    due = self._due.get(engine)
                if due is None or due > now:
                    continue
                with engine._ticking:
                    delay = engine.tick()
                self.ticks += 1
                with self._lock:
                    if engine in self._due and self._due[engine] <= now:  # not woken meanwhile
                        self._due[engine] = math.inf if delay is None else now + max(delay, self._period(len(order)))
            order = engine = None  # hold no closed session's engine while asleep
            finished = self._clock()
            with self._lock:
                self._busy.append((finished, finished - began))
                upcoming = min(self._due.values(), default=math.inf)
            wait = upcoming - self._clock()
            if wait > 0:
                self._event.wait(None if math.isinf(wait) else wait)
