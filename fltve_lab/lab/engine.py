"""The lab's engine: one thread that owns the controllers and the simulated clock.

The controllers are FLTVE (18) and the baseline(s) of ``LabSettings.baseline``: the
conventional (19), QP-based IK (:mod:`fltve_lab.control.qp_ik`) or both; ``snapshot.arms`` lists them in
the order of ``LabSettings.algorithms`` (FLTVE first).

Concurrency model (DESIGN.md): nothing but the engine thread touches a controller, a path or
the kinematics. Other threads (viser's callback pool, the display thread, tests) call the
public methods, which only store a new :class:`~fltve_lab.lab.settings.LabSettings` or a
command under a lock and wake the engine; the engine applies them between two steps and
publishes an immutable :class:`~fltve_lab.lab.snapshot.LabSnapshot`.

Pacing: every tick (about 50 Hz) the engine owes ``speed × Δwall / ι`` steps and runs them in
one batch, but stops stepping after :data:`STEP_BUDGET` of the tick so the GIL is left to the
web server and the display. Debt beyond :data:`MAX_LAG_S` of wall time is dropped rather than
caught up in a burst, and the measured ratio of simulated to wall time says honestly whether it
keeps up ("behind real time" in the page). When paused it sleeps on an event: no busy loop.

A step that raises (``DivergenceError`` from ``controller.step``, or anything unexpected)
pauses that controller only, keeping its last good state; the other carries on. Reset (or any
restart) recovers. A restart the core refuses (e.g. a robot that does not load, a task joint
the new robot lacks) changes nothing and says why in the page.

Everything the controllers run is built by the core from a :class:`~fltve_lab.run.config.RunConfig`
(``build_controller``, ``build_path``, ``build_task``; the band is the FLTVE controller's own
``build_limits`` band), so a lab run equals a headless run of the same config.
"""

from __future__ import annotations

import math
import threading
import time as _time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace
from typing import cast

import numpy as np

from fltve_lab.control.controllers import FltveController, MultistepController
from fltve_lab.errors import ConfigurationError, DivergenceError, FltveError
from fltve_lab.run.cycles import CycleTracker, path_period
from fltve_lab.model.kinematics import parse_axes
from fltve_lab.lab.drift import BandLoss, band_loss_notice
from fltve_lab.lab.ring import RingBuffer
from fltve_lab.lab.settings import NOISE_FIELDS, RESTART_FIELDS, TARGET_PATH, LabSettings
from fltve_lab.lab.snapshot import (
    REACH_FRACTION,
    ArmHistory,
    ArmRecord,
    ArmView,
    History,
    LabSnapshot,
    RealTimeStats,
    RecordedRun,
    RobotView,
    TaskView,
    robot_view,
    task_view,
)
from fltve_lab.model.limits import JointLimits
from fltve_lab.model.paths import Path, TargetPath
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.run.config import RunConfig, build_controller, build_path, build_task
from fltve_lab.run.results import compute_metrics
from fltve_lab.run.simulate import sample_bounds
from fltve_lab.model.tasks import make_task

__all__ = ["LabEngine", "TICK_S", "STEP_BUDGET", "MAX_LAG_S", "RECORD_PERIOD_S", "WINDOW_S", "ARM_LABELS"]

TICK_S = 0.02
"""Engine tick (s): steps are batched per tick; parameters apply at tick boundaries."""

STEP_BUDGET = 0.7
"""Fraction of a tick the engine may spend stepping; the rest is left to the server."""

MAX_LAG_S = 0.25
"""Wall-time debt (s) beyond which owed steps are dropped instead of caught up."""

MAX_BATCH = 4096
"""Rows of the per-arm fold buffer (steps between two margin / drift folds)."""

ERROR_BACKOFF_S = 0.5
"""After an unexpected engine error the thread waits this long before its next tick: a fault
that repeats must not turn into a loop that burns a core."""

PUBLISH_MIN_S = 0.04
"""While playing, snapshots are at least this far apart (s): the display's period (25 Hz)."""

PUBLISH_MAX_S = 0.25
"""... and at most this far apart even when no display takes them (tests, headless use)."""

RECORD_PERIOD_S = 0.01
"""Recorded samples are max(ι, this) simulated seconds apart (plots, traces, download)."""

WINDOW_S = 60.0
"""Simulated seconds of history kept in the ring buffers."""

DISPLAY_POINTS = 600
"""At most this many points per series go to the page (decimated from the rings)."""

ARM_LABELS = {"fltve": "FLTVE (18)", "conventional": "conventional (19)", "qp": "QP IK (pink)"}

_RATE_WINDOW_S = 2.0


def _excerpt(text: str, limit: int = 300) -> str:
    """At most ``limit`` characters of an error message for the page (a value can be huge)."""
    return text if len(text) <= limit else f"{text[:limit]}…"


def clamp_to_reach(point: np.ndarray, base: np.ndarray, reach: float) -> tuple[np.ndarray, bool]:
    """``point`` pulled back onto the ball of radius :data:`REACH_FRACTION` × ``reach`` around
    ``base`` if it lies outside (same axes for both, metres); and whether it was pulled back.

    A target beyond the reach has no exact solution with every joint inside its band; a drag
    there would make FLTVE diverge every time instead of stretching towards it.
    """
    offset = point - base
    distance = float(np.linalg.norm(offset))
    limit = REACH_FRACTION * reach
    if distance <= limit:
        return point, False
    return base + offset * (limit / distance), True


def limit_tolerance(half_width: float) -> float:
    """Distance from a limit (rad) within which a joint counts as "at the limit" in the scene.

    One degree, or a tenth of the half width for narrow bands, so FLTVE pressing on a limit
    shows up while a joint merely near the middle does not.
    """
    return min(math.radians(1.0), 0.1 * half_width)


class _Arm:
    """Engine-private runtime of one controller (touched by the engine thread only)."""

    def __init__(self, name: str, controller: MultistepController, q0: np.ndarray, batch: int,
                 period: float | None = None):
        self.name = name
        self.controller = controller
        self.failure: str | None = None
        self.cycles = CycleTracker(controller.dt, period, q0)  # joint change per period of the path
        self.band_loss: BandLoss | None = None  # when this arm first left its band
        self.q0_sum = float(np.sum(q0))
        self.batch = np.empty((batch, q0.size))
        self.batch_time = np.empty(batch)
        self.batch_count = 0
        self.max_violation = -math.inf
        self.max_drift = 0.0
        self.task_reference = self.q0_sum  # w·q when the task was set (t₀ or a change)

    @property
    def alive(self) -> bool:
        return self.failure is None


class LabEngine:
    """Both controllers, the clock and the history, driven by one background thread.

    Args:
        robot: The arm (kinematics, q(t₀)); see :func:`fltve_lab.model.robots.load_robot`.
        settings: Initial settings; ``settings.robot`` None (the default) means ``robot``.
        path_scale: Size of the paper's path and the circle relative to the paper's.
        clock: Wall clock in seconds (injectable for tests).
        loader: Loads a robot by name when the user switches (default
            :func:`fltve_lab.model.robots.load_robot`); each robot is loaded once and kept.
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
        self._driver = None  # a Stepper that ticks this engine instead of its own thread
        self._ticking = threading.Lock()  # held by a Stepper during this engine's tick
        self._snapshot: LabSnapshot | None = None

        # Engine-thread state (built here before the thread exists, then only there).
        self._settings = self._requested
        self._applied_resets = 0
        self._epoch = 0
        self._version = 0
        self._message: str | None = None
        self._tick_ms = RingBuffer(500, 1)
        self._rate_window: deque[tuple[float, float, int]] = deque()
        self._dropped_s = 0.0
        self._robot_view: RobotView | None = None
        self._target_clamped = False
        self._last_wall = self._clock()
        self._debt = 0.0
        self._was_playing = False
        self._published_at = -math.inf
        self._taken = True
        self.busy_s = 0.0
        self._tick_stats: tuple[float, float] = (math.nan, math.nan)
        self._tick_stats_at = -math.inf
        """Wall seconds spent in :meth:`tick` so far (CPU share per session in the benchmarks)."""
        self._rebuild(self._settings)
        self._publish()

    # ----------------------------------------------------------------- thread-safe API

    def start(self) -> "LabEngine":
        """Start the engine thread (idempotent); returns self."""
        with self._lock:
            if self._driver is not None:
                raise RuntimeError("this engine is ticked by a Stepper")
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="fltve-lab-engine", daemon=True)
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
        """Whether the engine thread (its own, or its Stepper's) is alive."""
        if self._driver is not None:
            return self._driver.running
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
                n = self._n_joints
                task = make_task(requested.task)
                assert task is not None  # a stored task is never "none"
                task.matrices(0.0, n)  # raises: joint index out of range, with 1..n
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
        """Move the draggable target to ``point`` (scene coordinates, 3 numbers, metres).

        Only the tracked axes are used; a point farther than :data:`REACH_FRACTION` × reach from
        the base is pulled back onto that sphere (:func:`clamp_to_reach`). Ignored unless the
        path is "target". Thread-safe: the target path holds its own lock, so the engine reads
        it at its next step.

        Returns:
            The target actually set, in scene coordinates (for the gizmo), or None if ignored.
        """
        self.on_request()
        point = np.asarray(point, dtype=float).reshape(-1)
        if point.shape != (3,) or not np.all(np.isfinite(point)):
            raise ConfigurationError(f"target must be 3 finite numbers (x, y, z in metres), got {point!r}")
        path, axes, base, reach, scene_base = self._target_frame  # one consistent read
        if not isinstance(path, TargetPath):
            return None
        target, clamped = clamp_to_reach(point[axes], base[axes], reach)
        path.set_target(target)
        self._target_clamped = clamped
        scene = scene_base.copy()
        scene[axes] = target
        return scene

    def request_export(self) -> Future:
        """Ask for the recorded window at full resolution; the engine fulfils it next tick.

        Returns:
            A future resolving to a :class:`~fltve_lab.lab.snapshot.RecordedRun`.
        """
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
            self._taken = True
            assert self._snapshot is not None
            return self._snapshot

    def wait_for(
        self, predicate: Callable[[LabSnapshot], bool], timeout: float = 10.0
    ) -> LabSnapshot:
        """Block until a published snapshot satisfies ``predicate``.

        Raises:
            TimeoutError: Not within ``timeout`` seconds (the message shows the last step).
        """
        deadline = _time.monotonic() + timeout
        with self._published:
            while not predicate(self._snapshot):
                left = deadline - _time.monotonic()
                if left <= 0:
                    snap = self._snapshot
                    raise TimeoutError(f"lab state not reached within {timeout} s (step {snap.step}, t = {snap.time:.4g} s)")
                self._published.wait(left)
            return self._snapshot

    def wait_newer(self, version: int, timeout: float) -> LabSnapshot:
        """The latest snapshot once its version exceeds ``version``, or after ``timeout`` s."""
        with self._published:
            if self._snapshot.version <= version:
                self._published.wait(timeout)
            return self._snapshot

    # --------------------------------------------------------------- engine thread

    def _run(self) -> None:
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
        self._message = f"engine error, paused: {type(error).__name__}: {_excerpt(str(error))}"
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

        Called by the engine's own thread, or by a :class:`~fltve_lab.lab.pacing.Stepper` that
        ticks many sessions' engines in turn from one thread (only one thread ever ticks an
        engine). Never raises: a failure pauses and is shown in the page.

        Returns:
            Seconds until this engine wants its next tick: 0 when a request is waiting, about
            :data:`TICK_S` minus the work when playing, None when paused (wake on a request).
        """
        started = self._clock()
        try:
            changed = self._apply_requests()
            playing = self._settings.playing and self._any_alive()
            if playing and not self._was_playing:
                self._last_wall, self._debt = started, 0.0  # owe nothing for the time spent paused
                self._rate_window.clear()
            deadline = started + STEP_BUDGET * TICK_S
            done = 0
            if playing:
                dt = self._settings.dt
                self._debt += self._settings.speed * (started - self._last_wall) / dt
                done = self._advance(int(self._debt), deadline)
                self._debt -= done
                cap = self._settings.speed * MAX_LAG_S / dt
                if self._debt > cap:  # cannot keep up: skip ahead rather than burst, and say so
                    self._dropped_s += (self._debt - cap) * dt
                    self._debt = cap
                self._note_rate(started)
            else:
                pending = self._take_pending_steps()
                if pending:
                    done = self._advance(pending, deadline)
                    if done < pending and self._any_alive():
                        self._return_pending_steps(pending - done)
                    # Every live arm failed on the first step (done = 0): publish the failure.
                    changed = changed or not self._any_alive()
            if self._settings.playing and not self._any_alive():
                self._force_pause()  # both controllers failed: nothing left to play
                changed = True
            self._last_wall, self._was_playing = started, playing
            # Snapshots cost more than a step: while playing, one per display period at most
            # (sooner when the display has taken the last one); at once after a change or Step.
            if changed or (done and (not playing or self._publish_due(started))):
                self._publish()
                self._published_at = started
            self._serve_exports()
        except Exception as error:  # a bug must not kill the lab: pause and say why
            try:
                self._recover(error)
            except Exception:  # noqa: BLE001 - nothing may end the engine's thread
                pass
            self._was_playing = False
            return ERROR_BACKOFF_S  # never a hot retry loop
        work = self._clock() - started
        self.busy_s += work
        if self._was_playing:
            self._tick_ms.append(np.array([work * 1e3]))
        if self._has_requests():
            return 0.0
        return max(0.0, TICK_S - work) if self._was_playing else None

    def _publish_due(self, now: float) -> bool:
        since = now - self._published_at
        return since >= PUBLISH_MAX_S or (self._taken and since >= PUBLISH_MIN_S)

    @property
    def playing(self) -> bool:
        """Whether the simulated clock is advancing (as of the last tick)."""
        return self._was_playing

    @property
    def behind(self) -> bool:
        """Whether the engine owes more than one tick of steps (it is not keeping up)."""
        return self._was_playing and self._debt * self._settings.dt > self._settings.speed * TICK_S * 1.5

    def _any_alive(self) -> bool:
        return any(arm.alive for arm in self._arms)

    def _has_requests(self) -> bool:
        with self._lock:
            return bool(
                self._pending_steps
                or self._exports
                or self._requested != self._settings
                or self._reset_requests != self._applied_resets
            )

    def _take_pending_steps(self) -> int:
        with self._lock:
            if self._requested != self._settings or self._reset_requests != self._applied_resets:
                # A change arrived after this tick applied the requests: apply it first (the loop
                # comes straight back), so Step runs what the user asked for before pressing it.
                return 0
            pending, self._pending_steps = self._pending_steps, 0
        return pending

    def _return_pending_steps(self, count: int) -> None:
        with self._lock:
            self._pending_steps += count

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
                self._message = f"not applied: {_excerpt(reason)}"
            return True
        if requested != self._settings:
            configs = {name: self._run_config(name, requested) for name in self._configs}
            self._configs = configs
            if requested.lam != self._settings.lam:
                for arm in self._arms:
                    arm.controller.gain = requested.gain
            if requested.task_name != self._settings.task_name:
                for arm in self._arms:  # FLTVE and QP IK have a layer 4; (19) has none
                    if hasattr(arm.controller, "task"):
                        arm.controller.task = build_task(configs[arm.name], self.robot)
                self._set_task_view(requested.task_name, self._fltve.task, restart_drift=True)
            if requested.noise_changed(self._settings):
                for arm in self._arms:  # a fresh seeded sequence from this step on
                    arm.controller.disturbance = configs[arm.name].disturbance()
            if requested.home_gain != self._settings.home_gain:
                self._fltve.home_gain = requested.home_gain  # the pull toward q(t₀), from the next step
            if requested.speed != self._settings.speed:
                self._rate_window.clear()
            self._settings = requested
            changed = True
        return changed

    def _run_config(self, algorithm: str, settings: LabSettings, robot: Robot | None = None) -> RunConfig:
        """The headless :class:`RunConfig` equivalent to the lab settings for one controller.

        FLTVE runs ``settings.formula``; the conventional controller keeps its own (19), QP IK is
        one-step (Euler).
        """
        robot = robot or self.robot
        return RunConfig(
            algorithm=algorithm,
            dt=settings.dt,
            gain=settings.gain,
            width_deg=settings.width_deg,
            posture=settings.posture,
            task=settings.task_name,
            limits=settings.limits,
            formula=settings.formula if algorithm == "fltve" else None,
            home_gain=settings.home_gain if algorithm == "fltve" else 0.0,
            path=settings.path,
            duration=max(80.0, settings.dt),
            q0=tuple(float(v) for v in robot.q0),
            robot=robot.name,
            ee_frame=robot.ee_frame,
            axes=robot.axes,
            path_scale=self.path_scale,
            **{name: getattr(settings, name) for name in NOISE_FIELDS},
        )

    def _robot_for(self, name: str) -> Robot:
        """The robot called ``name``, loaded once (raises RobotError if it does not load)."""
        robot = self._robots.get(name)
        if robot is None:
            robot = self._loader(name)
            self._robots[name] = robot
        return robot

    def _rebuild(self, settings: LabSettings) -> None:
        """Restart from q(t₀): new controllers, path, band and empty history.

        Everything is built into locals before anything is replaced, so any exception (a
        ``FltveError`` refusal, or a ``MemoryError``) leaves the running lab exactly as it was:
        the error path can then still publish it.
        """
        robot = self._robot_for(settings.robot)
        q0 = np.array(robot.q0, dtype=float)
        configs = {name: self._run_config(name, settings, robot) for name in settings.algorithms}
        controllers = {name: build_controller(config, robot, q0) for name, config in configs.items()}
        path = build_path(configs["fltve"], robot, q0)
        view = robot_view(robot) if robot is not self.robot or self._robot_view is None else self._robot_view
        if view is not self._robot_view:
            self._warm_up(configs, robot, q0, path.position(0.0))
        axes = parse_axes(robot.axes)
        scene_base = view.link_points0[-1].copy()  # untracked scene axes of l_d(t): the EE at q(t₀)
        # The fold buffer only batches the margin / drift bookkeeping; capped so a tiny ι or a
        # high speed cannot ask for an absurd allocation.
        batch = min(int(TICK_S / settings.dt * 4 * max(1.0, settings.speed)) + 16, MAX_BATCH)
        period = path_period(path)
        arms = [_Arm(name, controllers[name], q0, batch, period) for name in configs]
        record_every = max(1, round(RECORD_PERIOD_S / settings.dt))
        capacity = int(math.ceil(WINDOW_S / (record_every * settings.dt)))
        m, n = robot.kinematics.task_dim, view.n
        shared_ring = RingBuffer(capacity, 1 + m + 3 + 2 * n)
        arm_rings = [RingBuffer(capacity, 3 * n + m + 5) for _ in arms]
        fltve = cast(FltveController, arms[0].controller)

        # Nothing below allocates much or can be refused: the lab switches in one go.
        self.robot, self._kinematics, self._q0, self._robot_view = robot, robot.kinematics, q0, view
        self._n_joints = view.n
        self._axes = axes
        self._scene_base = scene_base
        self._configs = configs
        self._arms = arms
        self._fltve = fltve
        self._band: JointLimits = fltve.limits
        self._lower, self._upper = self._band.bounds(0.0)
        self._tolerance = limit_tolerance(math.radians(settings.width_deg))
        self._path: Path = path
        self._target_frame = (path, axes, view.base.copy(), view.reach, scene_base)
        self._target_clamped = False
        self._set_task_view(settings.task_name, fltve.task, restart_drift=False)
        self._record_every = record_every
        self._shared_ring = shared_ring
        self._arm_rings = arm_rings
        self._path_curve = self._sample_curve(path)
        self._shared_row = np.empty(shared_ring.width)
        self._arm_row = np.empty(arm_rings[0].width)
        self._step = 0
        self._stepping_s = 0.0
        self._epoch += 1
        self._dropped_s = 0.0
        self._rate_window.clear()
        self._message = None
        self._settings = settings

    def _set_task_view(self, name: str, task, restart_drift: bool) -> None:
        """Describe FLTVE's layer-4 task for the page and restart the task drift: from q(t₀)
        at a restart, from each arm's q now at a live task change."""
        t = self._step * self._settings.dt if restart_drift else 0.0
        if restart_drift:
            for arm in self._arms:
                self._fold(arm)  # the steps so far count against the old task's quantity
        self._task_view: TaskView = task_view(name, task, self._n_joints, t)
        weights = self._task_view.weights
        for arm in self._arms:
            arm.task_reference = float(weights @ (arm.controller.q if restart_drift else self._q0))
            arm.max_drift = 0.0

    @staticmethod
    def _warm_up(configs: dict[str, RunConfig], robot: Robot, q0: np.ndarray, target: np.ndarray) -> None:
        """Step throwaway copies of the controllers once, so a compiled back end (numba)
        compiles (or loads its cache) now, before anyone watches, not on the first Play."""
        for config in configs.values():
            try:
                build_controller(config, robot, q0).step(target)
            except DivergenceError:
                pass  # the real run will say so where the user sees it

    def _sample_curve(self, path: Path) -> np.ndarray | None:
        """The whole fixed path in the scene (one period), or None for the target."""
        if isinstance(path, TargetPath):
            return None
        period = float(getattr(path, "period", 48.0))  # the paper's path repeats every 48 s
        times = np.linspace(0.0, period, 961)
        return np.array([self._to_scene(path.position(t)) for t in times])

    def _to_scene(self, point: np.ndarray) -> np.ndarray:
        scene = self._scene_base.copy()
        scene[self._axes] = point
        return scene

    def _advance(self, count: int, deadline: float) -> int:
        """Run up to ``count`` steps of both live controllers; stop early at ``deadline``."""
        path, dt, clock = self._path, self._settings.dt, self._clock
        arms = [arm for arm in self._arms if arm.alive]
        done = 0
        started = clock()
        while done < count and arms:
            k = self._step
            target = path.position(k * dt)
            if k % self._record_every == 0:
                self._record(k * dt, target)
            for arm in arms:
                if arm.batch_count == arm.batch.shape[0]:
                    self._fold(arm)
                try:
                    q = arm.batch[arm.batch_count] = arm.controller.step(target)
                    arm.batch_time[arm.batch_count] = (k + 1) * dt
                    arm.batch_count += 1
                    arm.cycles.observe(k + 1, q)
                except DivergenceError as error:
                    arm.failure = f"{ARM_LABELS[arm.name]} paused: {error}{self._failure_hint()}"
                except Exception as error:  # e.g. a kinematics bug: pause this arm, keep serving
                    arm.failure = f"{ARM_LABELS[arm.name]} paused: {type(error).__name__}: {error}"
            arms = [arm for arm in arms if arm.alive]
            if not arms:
                break  # both paused: the clock stops at the last step either could take
            self._step += 1
            done += 1
            if done % 8 == 0 and clock() > deadline:
                break
        self._stepping_s += clock() - started
        # The batches are folded when full and before a snapshot or a download reads the run's
        # worst margin (_publish, _recorded_run): once per tick would cost more than the steps.
        return done

    def _fold_all(self) -> None:
        for arm in self._arms:
            self._fold(arm)

    def _failure_hint(self) -> str:
        hints = []
        n, m = self._n_joints, self._kinematics.task_dim
        rows = self._task_view.A.shape[0]
        if m + rows >= n:
            hints.append(f"with n = {n} joints, tracking (m = {m}) and the layer-4 task ({rows} row) leave no "
                         "freedom to respect the limits: set the task to none, widen the band or take more joints")
        if self._settings.path == TARGET_PATH:
            hints.append(f"the dragged target is kept within {REACH_FRACTION:g} × reach, but it may still be out of "
                         "reach with every joint inside its band (FLTVE then has no exact solution), or it moved too fast")
        return "".join(f"; {hint}" for hint in hints)

    def _fold(self, arm: _Arm) -> None:
        """Fold the batch of q(t_k) into the run's worst margin and task drift (every step
        counts), against the band at each step's own time."""
        count = arm.batch_count
        if count == 0:
            return
        q = arm.batch[:count]
        lower, upper = sample_bounds(self._band, arm.batch_time[:count], self._n_joints)
        weights = self._task_view.weights
        if np.all(weights == 1.0):  # Σq: the core's posture drift
            metrics = compute_metrics(q, lower, upper, np.empty(0), reference_sum=arm.task_reference)
            drift = metrics.max_posture_drift
        else:
            metrics = compute_metrics(q, lower, upper, np.empty(0))
            drift = float(np.max(np.abs(q @ weights - arm.task_reference)))
        arm.max_violation = max(arm.max_violation, metrics.max_limit_violation)
        arm.max_drift = max(arm.max_drift, drift)
        if arm.max_violation > 0 and arm.band_loss is None:
            cycles = arm.cycles.metrics
            home_gain = getattr(arm.controller, "home_gain", 0.0)
            arm.band_loss = BandLoss(float(arm.batch_time[count - 1]), cycles.cycles, cycles.cycle_change, home_gain)
        arm.batch_count = 0

    def _record(self, t: float, target: np.ndarray) -> None:
        """Append one sample of every controller at t (the state before the step from t).

        Rows are filled in place (no concatenation): this runs every recorded step of every
        session. f(q) is the end effector's link point on the tracked axes (one kinematics
        call per arm, not two).
        """
        kin, n, m = self._kinematics, self._n_joints, self._kinematics.task_dim
        lower, upper = self._band.bounds(t)
        row = self._shared_row
        row[0] = t
        row[1 : 1 + m] = target
        row[1 + m : 4 + m] = self._scene_base
        row[1 + m + np.asarray(self._axes)] = target
        row[4 + m : 4 + m + n] = lower
        row[4 + m + n :] = upper
        self._shared_ring.append(row)
        weights = self._task_view.weights
        row = self._arm_row
        for arm, ring in zip(self._arms, self._arm_rings):
            state = arm.controller.state
            q = state[:n]
            ee = kin.link_points(q)[-1]
            position = ee[self._axes]
            row[:n] = q
            row[n : 3 * n] = state[n:] if state.size == 3 * n else np.nan
            row[3 * n : 3 * n + m] = position
            row[3 * n + m : 3 * n + m + 3] = ee
            row[-2] = math.sqrt(float(np.dot(position - target, position - target)))
            row[-1] = float(weights @ q)
            ring.append(row)

    def _note_rate(self, now: float) -> None:
        window = self._rate_window
        window.append((now, self._step * self._settings.dt, self._step))
        while len(window) > 2 and now - window[0][0] > _RATE_WINDOW_S:
            window.popleft()

    def _stats(self) -> RealTimeStats:
        window = self._rate_window
        ratio, steps_per_s = math.nan, 0.0
        if self._settings.playing and len(window) >= 2 and window[-1][0] > window[0][0]:
            span = window[-1][0] - window[0][0]
            ratio = (window[-1][1] - window[0][1]) / (self._settings.speed * span)
            steps_per_s = (window[-1][2] - window[0][2]) / span
        now = self._clock()
        if now - self._tick_stats_at >= 1.0 or not self._settings.playing:
            ticks = self._tick_ms.view()[:, 0]  # percentiles of 500 ticks: once a second is enough
            self._tick_stats = ((float(np.median(ticks)), float(np.percentile(ticks, 95))) if ticks.size
                                else (math.nan, math.nan))
            self._tick_stats_at = now
        behind = bool(self._settings.playing and self._any_alive() and len(window) >= 2
                      and window[-1][0] - window[0][0] >= 0.5 and ratio < 0.95)
        return RealTimeStats(
            ratio=ratio,
            behind=behind,
            steps_per_s=steps_per_s,
            tick_median_ms=self._tick_stats[0],
            tick_p95_ms=self._tick_stats[1],
            dropped_s=self._dropped_s,
        )

    def _arm_view(self, arm: _Arm, target: np.ndarray) -> ArmView:
        kin, n = self._kinematics, self._n_joints
        controller = arm.controller
        state = controller.state
        q = state[:n].copy()
        position = kin.position(q)
        margin_upper, margin_lower = self._upper - q, q - self._lower
        violation = -np.minimum(margin_upper, margin_lower)
        margin = float(np.max(violation))
        drift = abs(float(self._task_view.weights @ q) - arm.task_reference)
        fltve = state.size == 3 * n
        return ArmView(
            name=arm.name,
            label=ARM_LABELS[arm.name],
            state=state,
            q=q,
            link_points=kin.link_points(q),
            position=position,
            error=float(np.linalg.norm(position - target)),
            margin=margin,
            margin_upper=margin_upper,
            margin_lower=margin_lower,
            slack_upper=state[n : 2 * n].copy() if fltve else None,
            slack_lower=state[2 * n :].copy() if fltve else None,
            drift=drift,
            max_violation=max(arm.max_violation, margin),
            max_drift=max(arm.max_drift, drift),
            at_limit=violation > -self._tolerance,
            beyond=violation > 0,
            steps=controller.step_index,
            failure=arm.failure,
            cycles=arm.cycles.metrics,
            notice=band_loss_notice(arm.band_loss) if fltve else None,
        )

    def _history(self) -> History:
        n, m = self._n_joints, self._kinematics.task_dim
        stride = max(1, math.ceil(len(self._shared_ring) / DISPLAY_POINTS))
        picked = self._shared_ring.indices(stride)
        shared = self._shared_ring.rows(picked)
        arms = []
        for ring in self._arm_rings:
            rows = ring.rows(picked)
            q = rows[:, :n]
            arms.append(ArmHistory(q=q, ee=rows[:, 3 * n + m : 3 * n + m + 3], error=rows[:, -2],
                                   joint_sum=q.sum(axis=1), task_value=rows[:, -1]))
        bands = 1 + m + 3
        return History(time=shared[:, 0], desired=shared[:, 1 + m : bands], lower=shared[:, bands : bands + n],
                       upper=shared[:, bands + n :], arms=tuple(arms))

    def _publish(self) -> None:
        """Build an immutable snapshot and hand it to readers."""
        self._fold_all()
        t = self._step * self._settings.dt
        target = self._path.position(t)
        self._lower, self._upper = self._band.bounds(t)
        self._version += 1
        snapshot = LabSnapshot(
            version=self._version,
            epoch=self._epoch,
            settings=self._settings,
            step=self._step,
            time=t,
            target=target,
            target_scene=self._to_scene(target),
            lower=self._lower.copy(),
            upper=self._upper.copy(),
            arms=tuple(self._arm_view(arm, target) for arm in self._arms),
            history=self._history(),
            path_curve=self._path_curve,
            stats=self._stats(),
            robot=self._robot_view,
            task=self._task_view,
            target_clamped=self._target_clamped and self._settings.path == TARGET_PATH,
            message=self._message,
        )
        with self._published:
            self._snapshot = snapshot
            self._taken = False
            self._published.notify_all()

    def _serve_exports(self) -> None:
        with self._lock:
            futures, self._exports = self._exports, []
        if not futures:
            return
        run = self._recorded_run()
        for future in futures:
            future.set_result(run)

    def _recorded_run(self) -> RecordedRun:
        self._fold_all()
        n, m = self._n_joints, self._kinematics.task_dim
        shared = self._shared_ring.view()
        bands = 1 + m + 3
        records = []
        for arm, ring in zip(self._arms, self._arm_rings):
            rows = ring.view()
            is_fltve = arm.name == "fltve"
            records.append(
                ArmRecord(
                    name=arm.name,
                    q=rows[:, :n],
                    slack_upper=rows[:, n : 2 * n] if is_fltve else None,
                    slack_lower=rows[:, 2 * n : 3 * n] if is_fltve else None,
                    actual=rows[:, 3 * n : 3 * n + m],
                    error=rows[:, -2],
                    steps=arm.controller.step_index,
                    max_violation=arm.max_violation,
                    max_drift=arm.max_drift,
                    failure=arm.failure,
                    config=self._configs[arm.name],
                )
            )
        return RecordedRun(
            settings=self._settings,
            steps=self._step,
            stepping_s=self._stepping_s,
            robot_name=self.robot.name,
            path_scale=self.path_scale,
            q0=self._q0.copy(),
            time=shared[:, 0],
            desired=shared[:, 1 : 1 + m],
            lower=shared[:, bands : bands + n],
            upper=shared[:, bands + n :],
            arms=tuple(records),
        )
