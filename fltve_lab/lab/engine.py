"""The lab's engine: one thread that owns the controllers (FLTVE (18) and the baseline(s) of
``LabSettings.baseline``, in the order of ``LabSettings.algorithms``) and the simulated clock.

Concurrency model (DESIGN.md): nothing but the engine thread touches a controller, a path or
the kinematics. Other threads (viser's callback pool, the display thread, tests) call the
public methods, which only store a new :class:`~fltve_lab.lab.settings.LabSettings` or a
command under a lock and wake the engine; the engine applies them between two steps and
publishes an immutable :class:`~fltve_lab.lab.snapshot.LabSnapshot`.

Every tick the engine runs the steps it owes in one batch, paced by :mod:`fltve_lab.lab.pacing`;
when paused it sleeps on an event: no busy loop. What runs between two restarts (controllers,
path, band, recording) is a :class:`~fltve_lab.lab.runtime.Runtime`.

A step that raises (``DivergenceError`` from ``controller.step``, or anything unexpected)
pauses that controller only, keeping its last good state; the other carries on. Reset (or any
restart) recovers. A restart the core refuses (e.g. a robot that does not load, a task joint
the new robot lacks) changes nothing and says why in the page.
"""

from __future__ import annotations

import math
import threading
import time as _time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace

import numpy as np

from fltve_lab.errors import ConfigurationError, FltveError
from fltve_lab.lab.pacing import HISTORY_PERIOD_S, STEP_BUDGET, TICK_S, Pacer
from fltve_lab.lab.runtime import Runtime, clamp_to_reach
from fltve_lab.lab.settings import RESTART_FIELDS, TARGET_PATH, LabSettings
from fltve_lab.lab.snapshot import LabSnapshot
from fltve_lab.lab.text import shorten
from fltve_lab.model.paths import TargetPath
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.model.tasks import make_task

__all__ = ["LabEngine", "ERROR_BACKOFF_S", "MESSAGE_CHARS"]

ERROR_BACKOFF_S = 0.5
"""After an unexpected engine error the thread waits this long before its next tick: a fault
that repeats must not turn into a loop that burns a core."""

MESSAGE_CHARS = 300
"""Characters of an error message the page quotes (a refused value can be huge)."""


class LabEngine:
    """The controllers, the clock and the history, driven by one background thread.

    Args:
        robot: The arm (kinematics, q(t₀)).
        settings: Initial settings; ``settings.robot`` None (the default) means ``robot``.
        path_scale: Size of the paper's path and the circle relative to the paper's.
        clock: Wall clock in seconds (injectable for tests).
        loader: Loads a robot by name when the user switches; each robot is loaded once and kept.
    """

    def __init__(
        self,
        robot: Robot,
        settings: LabSettings | None = None,
        *,
        path_scale: float = 1.0,
        clock: Callable[[], float] = _time.perf_counter,
        loader: Callable[[str], Robot] = load_robot,
    ):
        if not (math.isfinite(path_scale) and path_scale > 0):
            raise ConfigurationError(f"path scale must be a positive number, got {path_scale}")
        self.path_scale = float(path_scale)
        self._clock = clock
        self._loader = loader
        self._robots: dict[str, Robot] = {robot.name: robot}
        self.robot = robot
        settings = settings or LabSettings()
        if settings.robot is None:
            settings = settings.with_(robot=robot.name)

        self._lock = threading.Lock()
        self._published = threading.Condition(self._lock)
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._requested = settings
        self._reset_requests = 0
        self._pending_steps = 0
        self._exports: list[Future] = []
        self._thread: threading.Thread | None = None
        self.on_request: Callable[[], None] = lambda: None
        """Called on every request from the page (a session's idle clock listens)."""
        self._snapshot: LabSnapshot | None = None

        # Engine-thread state (built here before the thread exists, then only there).
        self._settings = self._requested
        self._applied_resets = 0
        self._epoch = 0
        self._version = 0
        self._message: str | None = None
        self._pacer = Pacer(clock)
        self._run: Runtime | None = None
        self._target_clamped = False
        self.tick_s = TICK_S
        """Seconds between two ticks while playing on its own thread (the server sets
        :func:`~fltve_lab.lab.pacing.tick_period` of the number of sessions)."""
        self._history = None  # the last decimated history published, of epoch _history_epoch
        self._history_epoch = -1
        self._history_at = -math.inf
        self._rebuild(self._settings)
        self._publish()

    # ----------------------------------------------------------------- thread-safe API

    def start(self) -> "LabEngine":
        """Start the engine thread (idempotent); returns self."""
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._run_thread, name="fltve-lab-engine", daemon=True)
                self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the engine thread and wait for it (at most ``timeout`` seconds)."""
        self._stop.set()
        self._wake.set()
        thread = self._thread
        if thread is not None:
            thread.join(timeout)

    @property
    def running(self) -> bool:
        """Whether the engine thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    @property
    def settings(self) -> LabSettings:
        """The latest requested settings (applied at the engine's next tick)."""
        with self._lock:
            return self._requested

    def update(self, **changes) -> LabSettings:
        """Request new settings; fields of :data:`~fltve_lab.lab.settings.RESTART_FIELDS`
        restart from q(t₀), the others apply at the next step.

        Returns:
            The validated requested settings.

        Raises:
            ConfigurationError: Unknown field or invalid value, or a task joint the robot does
                not have (nothing is changed).
        """
        self.on_request()
        with self._lock:
            requested = self._requested.with_(**changes)
            if requested.task is not None and requested.robot == self._requested.robot:
                task = make_task(requested.task)
                assert task is not None  # a stored task is never "none"
                task.matrices(0.0, self._run.n)  # raises: joint index out of range, with 1..n
            self._requested = requested
        self._wake.set()
        return requested

    def play(self) -> None:
        """Let simulated time advance with the wall clock (× speed)."""
        self.update(playing=True)

    def pause(self) -> None:
        """Stop simulated time; the engine thread sleeps."""
        self.update(playing=False)

    def step(self, count: int = 1) -> None:
        """Pause and advance ``count`` sampling gaps ι."""
        self.on_request()
        if count < 1:
            raise ConfigurationError(f"step count must be >= 1, got {count}")
        with self._lock:
            self._requested = self._requested.with_(playing=False)
            self._pending_steps += int(count)
        self._wake.set()

    def reset(self) -> None:
        """Restart every controller from q(t₀) with the requested settings (clears failures)."""
        self.on_request()
        with self._lock:
            self._reset_requests += 1
        self._wake.set()

    def set_target(self, point: np.ndarray) -> np.ndarray | None:
        """Move the draggable target to ``point`` (scene coordinates, 3 numbers, metres); returns the
        target actually set, in scene coordinates (for the gizmo), or None if ignored (the path is
        not "target").

        Only the tracked axes are used, pulled back within reach (:func:`~fltve_lab.lab.runtime.clamp_to_reach`).
        Thread-safe: the target path holds its own lock, so the engine reads it at its next step.
        """
        self.on_request()
        point = np.asarray(point, dtype=float).reshape(-1)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ConfigurationError(f"target must be 3 finite numbers (x, y, z in metres), got {point!r}")
        run = self._run  # one read: the engine thread may swap in a new run meanwhile
        if not isinstance(run.path, TargetPath):
            return None
        view = run.robot_view
        target, clamped = clamp_to_reach(point[run.axes], view.base[run.axes], view.reach)
        self._target_clamped = clamped  # before the target: a step that sees the new target sees its flag
        run.path.set_target(target)
        return run.to_scene(target)

    def request_export(self) -> Future:
        """Ask for the recorded window at full resolution: a future of a
        :class:`~fltve_lab.lab.snapshot.RecordedRun`, fulfilled by the engine at its next tick."""
        self.on_request()
        future: Future = Future()
        with self._lock:
            self._exports.append(future)
        self._wake.set()
        if not self.running:
            # No engine thread (e.g. a headless caller): the caller's thread is the owner.
            self._serve_exports()
        return future

    @property
    def latest(self) -> LabSnapshot:
        """The most recently published snapshot."""
        with self._lock:
            assert self._snapshot is not None  # set in __init__
            return self._snapshot

    def take(self) -> LabSnapshot:
        """The latest snapshot, for a display: marks it taken, so the engine publishes the next
        one as soon as the display period allows (a display that falls behind takes fewer and
        so costs the engine fewer snapshots)."""
        with self._lock:
            self._pacer.taken = True
            assert self._snapshot is not None
            return self._snapshot

    def wait_for(self, predicate: Callable[[LabSnapshot], bool], timeout: float = 10.0) -> LabSnapshot:
        """Block until a published snapshot satisfies ``predicate``; TimeoutError (naming the last
        step) if none does within ``timeout`` seconds."""
        deadline = _time.monotonic() + timeout
        with self._published:
            while not predicate(self._snapshot):
                left = deadline - _time.monotonic()
                if left <= 0:
                    snap = self._snapshot
                    raise TimeoutError(f"lab state not reached within {timeout} s (step {snap.step}, t = {snap.time:.4g} s)")
                self._published.wait(left)
            return self._snapshot

    # --------------------------------------------------------------- engine thread

    def _run_thread(self) -> None:
        """The engine's own thread (:meth:`start`): one :meth:`tick` per period, asleep when paused."""
        while not self._stop.is_set():
            delay = self.tick()
            if delay == 0.0:
                continue
            self._wake.wait(delay)
            self._wake.clear()

    def _recover(self, error: BaseException) -> None:
        """The engine's error path: pause, withdraw the request that failed, say why.

        Each part is guarded on its own, because the error may have left the state such that
        the next one fails too (publishing a snapshot, say); then the last published snapshot
        is re-issued with the message, which needs nothing but the lock.
        """
        self._message = f"engine error, paused: {type(error).__name__}: {shorten(str(error), MESSAGE_CHARS)}"
        try:
            with self._lock:  # what runs is what is requested: the failing change is not retried
                self._requested = self._settings.with_(playing=False)
                self._applied_resets = self._reset_requests
            self._settings = self._settings.with_(playing=False)
        except Exception:  # noqa: BLE001 - the settings are immutable and valid; belt and braces
            pass
        try:
            self._publish()
        except Exception as again:  # noqa: BLE001 - the error path must not raise
            with self._published:
                previous = self._snapshot
                self._version += 1
                self._snapshot = replace(previous, version=self._version, message=(
                    f"{self._message}; then {type(again).__name__} while reporting it"))
                self._published.notify_all()

    def tick(self) -> float | None:
        """Do one tick's work: apply requests, run the steps owed, publish, serve exports.

        Called by the engine's own thread (:meth:`start`), or by a headless caller that owns an
        engine without one (tests, benchmarks); only one thread ever ticks an engine. Never
        raises: a failure pauses and is shown in the page.

        Returns:
            Seconds until this engine wants its next tick: 0 when a request is waiting, about
            :attr:`tick_s` minus the work when playing, None when paused
            (wake on a request).
        """
        pacer = self._pacer
        started = self._clock()
        try:
            changed = self._apply_requests()
            run = self._run
            playing = self._settings.playing and run.any_alive()
            deadline = started + STEP_BUDGET * self.tick_s
            done = 0
            if playing:
                speed, dt = self._settings.speed, self._settings.dt
                done = run.advance(pacer.owed(started, speed, dt), deadline)
                pacer.paid(done, started, speed, dt, run.step)
            else:
                pending = self._take_pending_steps()
                if pending:
                    done = run.advance(pending, deadline)
                    if done < pending and run.any_alive():
                        with self._lock:  # the rest at the next tick
                            self._pending_steps += pending - done
                    # Every live arm failed on the first step (done = 0): publish the failure.
                    changed = changed or not run.any_alive()
            if self._settings.playing and not run.any_alive():
                self._force_pause()  # both controllers failed: nothing left to play
                changed = True
            pacer.end_tick(started, playing)
            # Snapshots cost more than a step: while playing, one per display period at most
            # (sooner when the display has taken the last one); at once after a change or Step.
            if changed or (done and (not playing or pacer.publish_due(started))):
                # A tenth of a tick early is on time: ticks 20 ms apart refresh every 200 ms.
                full = changed or not playing or started - self._history_at >= HISTORY_PERIOD_S - 0.1 * TICK_S
                self._publish(full)
                if full:
                    self._history_at = started
                pacer.published_at = started
            self._serve_exports()
        except Exception as error:  # a bug must not kill the lab: pause and say why
            try:
                self._recover(error)
            except Exception:  # noqa: BLE001 - nothing may end the engine's thread
                pass
            pacer.playing = False
            return ERROR_BACKOFF_S  # never a hot retry loop
        work = self._clock() - started
        pacer.worked(work)
        with self._lock:  # a request is waiting: tick again at once
            if self._pending_steps or self._exports or self._changes_waiting():
                return 0.0
        return max(0.0, self.tick_s - work) if pacer.playing else None

    @property
    def playing(self) -> bool:
        """Whether the simulated clock is advancing (as of the last tick)."""
        return self._pacer.playing

    @property
    def runtime(self) -> Runtime:
        """The run being stepped (controllers, path, band, recording), for inspection only:
        nothing but the thread that ticks the engine may change or step it."""
        return self._run

    @property
    def pacer(self) -> Pacer:
        """The engine's real-time pacing (step debt, measured rate, tick durations)."""
        return self._pacer

    @property
    def behind(self) -> bool:
        """Whether the engine owes more than one tick of steps (it is not keeping up)."""
        return self._pacer.behind(self._settings.speed, self._settings.dt)

    def _changes_waiting(self) -> bool:
        """Whether a settings change or a reset is requested but not applied (hold the lock)."""
        return self._requested != self._settings or self._reset_requests != self._applied_resets

    def _take_pending_steps(self) -> int:
        with self._lock:
            if self._changes_waiting():
                # A change arrived after this tick applied the requests: apply it first (the loop
                # comes straight back), so Step runs what the user asked for before pressing it.
                return 0
            pending, self._pending_steps = self._pending_steps, 0
        return pending

    def _force_pause(self) -> None:
        with self._lock:
            self._requested = self._requested.with_(playing=False)
        self._settings = self._settings.with_(playing=False)

    def _apply_requests(self) -> bool:
        """Bring the active settings to the requested ones, between steps. True if changed."""
        with self._lock:
            requested = self._requested
            resets = self._reset_requests
        changed = False
        if resets != self._applied_resets or self._settings.needs_restart(requested):
            self._applied_resets = resets
            try:
                self._rebuild(requested)
            except Exception as error:  # refused by the core, or worse (MemoryError): keep the run
                with self._lock:  # back to what runs, or the next tick would try again
                    self._requested = self._requested.with_(
                        **{name: getattr(self._settings, name) for name in (*RESTART_FIELDS, "task", "posture")}
                    )
                reason = str(error) if isinstance(error, FltveError) else f"{type(error).__name__}: {error}"
                self._message = f"not applied: {shorten(reason, MESSAGE_CHARS)}"
            return True
        if requested != self._settings:
            self._run.apply_live(self._settings, requested, self.path_scale)
            if requested.speed != self._settings.speed:
                self._pacer.clear_rate()
            self._settings = requested
            changed = True
        return changed

    def _robot_for(self, name: str) -> Robot:
        """The robot called ``name``, loaded once (raises RobotError if it does not load)."""
        if name not in self._robots:
            self._robots[name] = self._loader(name)
        return self._robots[name]

    def _rebuild(self, settings: LabSettings) -> None:
        """Restart from q(t₀): new controllers, path, band and empty history.

        Everything is built before anything is replaced, so any exception (a ``FltveError``
        refusal, or a ``MemoryError``) leaves the running lab exactly as it was: the error path
        can then still publish it.
        """
        robot = self._robot_for(settings.robot)
        same_robot = self._run is not None and robot is self.robot
        run = Runtime.build(settings, robot, self.path_scale, self._run.robot_view if same_robot else None,
                            self._clock)
        # Nothing below allocates much or can be refused: the lab switches in one go.
        self.robot, self._run = robot, run
        self._target_clamped = False
        self._epoch += 1
        self._pacer.restart()
        self._message = None
        self._settings = settings

    def _publish(self, full: bool = True) -> None:
        """Build an immutable snapshot and hand it to readers.

        Args:
            full: Also fold the steps into the worst margin / drift and rebuild the decimated
                history (:data:`~fltve_lab.lab.pacing.HISTORY_PERIOD_S`); False reuses the last
                history (the same object, so a display can tell that its charts are current).
        """
        run = self._run
        if full or self._history is None or self._history_epoch != self._epoch:
            run.fold_all()
            self._history, self._history_epoch = run.recorder.history(), self._epoch
        self._version += 1
        snapshot = run.snapshot(
            self._settings, version=self._version, epoch=self._epoch, history=self._history,
            stats=self._pacer.stats(self._settings.playing, self._settings.speed, run.any_alive()),
            target_clamped=self._target_clamped and self._settings.path == TARGET_PATH, message=self._message,
        )
        with self._published:
            self._snapshot = snapshot
            self._pacer.taken = False
            self._published.notify_all()

    def _serve_exports(self) -> None:
        with self._lock:
            futures, self._exports = self._exports, []
        if not futures:
            return
        recorded = self._run.recorded_run(self._settings, self.path_scale)
        for future in futures:
            future.set_result(recorded)
