"""One build of the lab from its settings: robot, controllers, path, band, task and recording.

Everything the controllers run is built by the core from a :class:`~fltve_lab.run.config.RunConfig`
(``build_controller``, ``build_path``, ``build_task``; the band is the FLTVE controller's own
``build_limits`` band), so a lab run equals a headless run of the same config. A restart from
q(t₀) builds a new :class:`Runtime`; live changes (λ, the task, noise, the home gain) edit the
running one between two steps.

Each controller runs in an :class:`ArmRun`: its failure, its bookkeeping and its view for the
page. The worst margin to the band and the task drift count every step, not only the displayed
ones: the steps of a tick are batched and folded (:meth:`ArmRun.fold`) before anything reads them.

Only the thread that ticks the engine touches a runtime (DESIGN.md, the lab's concurrency model).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import cast

import numpy as np

from fltve_lab.control.controllers import FltveController, MultistepController
from fltve_lab.errors import DivergenceError
from fltve_lab.lab.advice import BandLoss, band_loss_notice
from fltve_lab.lab.pacing import TICK_S
from fltve_lab.lab.recorder import Recorder
from fltve_lab.lab.settings import TARGET_PATH, LabSettings
from fltve_lab.lab.snapshot import (
    ARM_LABELS, REACH_FRACTION, ArmView, LabSnapshot, RecordedRun, RobotView, TaskView, robot_view, task_view,
)
from fltve_lab.model.disturbances import DISTURBANCE_FIELDS
from fltve_lab.model.kinematics import parse_axes
from fltve_lab.model.limits import JointLimits
from fltve_lab.model.paths import Path, TargetPath
from fltve_lab.model.robots import Robot
from fltve_lab.run.config import RunConfig, build_controller, build_path, build_task
from fltve_lab.run.cycles import CycleTracker, path_period
from fltve_lab.run.results import RunMetrics, RunResult, compute_metrics
from fltve_lab.run.simulate import sample_bounds

__all__ = ["Runtime", "ArmRun", "run_config", "clamp_to_reach", "MAX_BATCH", "limit_tolerance"]

MAX_BATCH = 4096
"""Rows of the per-arm fold buffer (steps between two margin / drift folds)."""


def limit_tolerance(half_width: float) -> float:
    """Distance from a limit (rad) within which a joint counts as "at the limit" in the scene.

    One degree, or a tenth of the half width for narrow bands, so FLTVE pressing on a limit
    shows up while a joint merely near the middle does not.
    """
    return min(math.radians(1.0), 0.1 * half_width)


class ArmRun:
    """Runtime of one controller ("fltve", "conventional" or "qp"), built by the core from the
    run's config; ``batch``: rows of the fold buffer; ``period``: the path's (s), or None.

    Attributes:
        failure: Why the controller is paused (shown in the page), or None while it steps.
        cycles: Joint change per period of the path.
        band_loss: When this arm first left its band, or None.
        batch, batch_time, batch_count: q(t_k) and t_k of the steps not folded yet.
        max_violation: Worst excess over the band so far (rad; negative: the smallest margin).
        max_drift: Worst |w·q − w·q(t_task)| so far.
        task_reference: w·q when the task was set (t₀ or a change).
    """

    def __init__(self, name: str, controller: MultistepController, q0: np.ndarray, batch: int,
                 period: float | None = None):
        self.name = name
        self.controller = controller
        self.failure: str | None = None
        self.cycles = CycleTracker(controller.dt, period, q0)
        self.band_loss: BandLoss | None = None
        self.batch = np.empty((batch, q0.size))
        self.batch_time = np.empty(batch)
        self.batch_count = 0
        self.max_violation = -math.inf
        self.max_drift = 0.0
        self.task_reference = float(np.sum(q0))

    @property
    def alive(self) -> bool:
        """Whether the controller still steps."""
        return self.failure is None

    def fold(self, band: JointLimits, n: int, weights: np.ndarray) -> None:
        """Fold the batch of q(t_k) into the run's worst margin and task drift (every step
        counts), against the band at each step's own time."""
        count = self.batch_count
        if count == 0:
            return
        q = self.batch[:count]
        lower, upper = sample_bounds(band, self.batch_time[:count], n)
        metrics = compute_metrics(q, lower, upper, np.empty(0), reference_sum=self.task_reference)
        if np.all(weights == 1.0):  # Σq: the core's posture drift
            drift = metrics.max_posture_drift
        else:
            drift = float(np.max(np.abs(q @ weights - self.task_reference)))
        self.max_violation = max(self.max_violation, metrics.max_limit_violation)
        self.max_drift = max(self.max_drift, drift)
        if self.max_violation > 0 and self.band_loss is None:
            cycles = self.cycles.metrics
            home_gain = getattr(self.controller, "home_gain", 0.0)
            self.band_loss = BandLoss(float(self.batch_time[count - 1]), cycles.cycles, cycles.cycle_change, home_gain)
        self.batch_count = 0

    def view(self, kinematics, n: int, lower: np.ndarray, upper: np.ndarray, task: TaskView,
             tolerance: float, target: np.ndarray) -> ArmView:
        """The controller as the page shows it now, against the band [lower, upper] (rad) and
        the desired point ``target``; ``tolerance`` is :func:`limit_tolerance` of the band."""
        controller = self.controller
        state = controller.state
        q = state[:n].copy()
        position = kinematics.position(q)
        margin_upper, margin_lower = upper - q, q - lower
        violation = -np.minimum(margin_upper, margin_lower)
        margin = float(np.max(violation))
        drift = abs(float(task.weights @ q) - self.task_reference)
        fltve = state.size == 3 * n
        return ArmView(
            name=self.name,
            label=ARM_LABELS[self.name],
            state=state,
            q=q,
            link_points=kinematics.link_points(q),
            position=position,
            error=float(np.linalg.norm(position - target)),
            margin=margin,
            margin_upper=margin_upper,
            margin_lower=margin_lower,
            slack_upper=state[n : 2 * n].copy() if fltve else None,
            slack_lower=state[2 * n :].copy() if fltve else None,
            drift=drift,
            max_violation=max(self.max_violation, margin),
            max_drift=max(self.max_drift, drift),
            at_limit=violation > -tolerance,
            beyond=violation > 0,
            steps=controller.step_index,
            failure=self.failure,
            cycles=self.cycles.metrics,
            notice=band_loss_notice(self.band_loss) if fltve else None,
        )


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


def run_config(algorithm: str, settings: LabSettings, robot: Robot, path_scale: float) -> RunConfig:
    """The headless :class:`RunConfig` equivalent to the lab settings for one controller.

    FLTVE runs ``settings.formula``; the conventional controller keeps its own (19), QP IK is
    one-step (Euler).
    """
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
        path_scale=path_scale,
        **{name: getattr(settings, name) for name in DISTURBANCE_FIELDS},
    )


def warm_up(configs: dict[str, RunConfig], robot: Robot, q0: np.ndarray, target: np.ndarray) -> None:
    """Step throwaway copies of the controllers once, so a compiled back end (numba)
    compiles (or loads its cache) now, before anyone watches, not on the first Play."""
    for config in configs.values():
        try:
            build_controller(config, robot, q0).step(target)
        except DivergenceError:
            pass  # the real run will say so where the user sees it


class Runtime:
    """The controllers of one run from q(t₀) and everything they are measured against (build it
    with :meth:`build`).

    Attributes:
        q0, robot_view, n, configs, fltve, task_view, recorder, dt: q(t₀) (rad), the robot's view
            for the page, its joint count, each controller's headless config, FLTVE's controller,
            its layer-4 task as the page shows it, the ring buffers, ι (s).
        axes, scene_base: The tracked scene axes and the end effector at q(t₀) in the scene
            (the untracked axes of l_d(t)).
        arms: The controllers' runtimes, FLTVE first.
        band, lower, upper: The band and its bounds at the last published time (rad).
        tolerance: "At the limit" distance (rad, :func:`limit_tolerance`).
        path: l_d(t) (a dragged target's is set from other threads: it has its own lock, and
            path, axes, robot_view and :meth:`to_scene` never change for a run).
        path_curve: The fixed path in the scene, or None for the target.
        step: Steps taken since q(t₀).
    """

    def __init__(self, robot: Robot, q0: np.ndarray, view: RobotView, configs: dict[str, RunConfig],
                 arms: list[ArmRun], path: Path, settings: LabSettings, clock: Callable[[], float]):
        self.robot, self.kinematics, self.q0, self.robot_view = robot, robot.kinematics, q0, view
        self.n = view.n
        self.axes = parse_axes(robot.axes)
        self.scene_base = view.link_points0[-1].copy()  # untracked scene axes of l_d(t): the EE at q(t₀)
        self.configs = configs
        self.arms = arms
        self.fltve = cast(FltveController, arms[0].controller)
        self.band: JointLimits = self.fltve.limits
        self.lower, self.upper = self.band.bounds(0.0)
        self.tolerance = limit_tolerance(math.radians(settings.width_deg))
        self.path = path
        self.dt = settings.dt
        self.step = 0
        self._clock = clock
        self._target_path = settings.path == TARGET_PATH
        self.recorder = Recorder(robot.kinematics, view.n, self.axes, self.scene_base, len(arms), settings.dt)
        self.set_task_view(settings.task_name, self.fltve.task, restart_drift=False)
        self.path_curve = self._sample_curve(path)

    @classmethod
    def build(cls, settings: LabSettings, robot: Robot, path_scale: float, view: RobotView | None,
              clock: Callable[[], float]) -> "Runtime":
        """Build a run from q(t₀): new controllers, path, band and empty history.

        Args:
            path_scale: Size of the paths relative to the paper's.
            view: The robot's view if it is the running robot's (not rebuilt, no warm-up), or None.
            clock: Wall clock (s) of the steps' ``deadline`` (:meth:`advance`).

        Raises:
            FltveError: The core refuses the settings (nothing is changed: the caller keeps
                the running build).
        """
        q0 = np.array(robot.q0, dtype=float)
        configs = {name: run_config(name, settings, robot, path_scale) for name in settings.algorithms}
        controllers = {name: build_controller(config, robot, q0) for name, config in configs.items()}
        path = build_path(configs["fltve"], robot, q0)
        if view is None:
            view = robot_view(robot)
            warm_up(configs, robot, q0, path.position(0.0))
        # The fold buffer only batches the margin / drift bookkeeping; capped so a tiny ι or a
        # high speed cannot ask for an absurd allocation.
        batch = min(int(TICK_S / settings.dt * 4 * max(1.0, settings.speed)) + 16, MAX_BATCH)
        period = path_period(path)
        arms = [ArmRun(name, controllers[name], q0, batch, period) for name in configs]
        return cls(robot, q0, view, configs, arms, path, settings, clock)

    def apply_live(self, old: LabSettings, new: LabSettings, path_scale: float) -> None:
        """Go from ``old`` to ``new`` settings that need no restart (λ, the task, noise, the home
        gain), between two steps: every controller keeps its state."""
        configs = {name: run_config(name, new, self.robot, path_scale) for name in self.configs}
        self.configs = configs
        if new.lam != old.lam:
            for arm in self.arms:
                arm.controller.gain = new.gain
        if new.task_name != old.task_name:
            for arm in self.arms:  # FLTVE and QP IK have a layer 4; (19) has none
                if hasattr(arm.controller, "task"):
                    arm.controller.task = build_task(configs[arm.name], self.robot)
            self.set_task_view(new.task_name, self.fltve.task, restart_drift=True)
        if new.noise_changed(old):
            for arm in self.arms:  # a fresh seeded sequence from this step on
                arm.controller.disturbance = configs[arm.name].disturbance()
        if new.home_gain != old.home_gain:
            self.fltve.home_gain = new.home_gain  # the pull toward q(t₀), from the next step

    def set_task_view(self, name: str, task, restart_drift: bool) -> None:
        """Describe FLTVE's layer-4 task for the page and restart the task drift: from q(t₀)
        at a restart, from each arm's q now at a live task change."""
        t = self.step * self.dt if restart_drift else 0.0
        if restart_drift:
            self.fold_all()  # the steps so far count against the old task's quantity
        self.task_view: TaskView = task_view(name, task, self.n, t)
        weights = self.task_view.weights
        for arm in self.arms:
            arm.task_reference = float(weights @ (arm.controller.q if restart_drift else self.q0))
            arm.max_drift = 0.0

    def _sample_curve(self, path: Path) -> np.ndarray | None:
        """The whole fixed path in the scene (one period), or None for the target."""
        if isinstance(path, TargetPath):
            return None
        period = float(getattr(path, "period", 48.0))  # the paper's path repeats every 48 s
        return np.array([self.to_scene(path.position(t)) for t in np.linspace(0.0, period, 961)])

    def to_scene(self, point: np.ndarray) -> np.ndarray:
        """A point of the tracked axes (metres) in the scene."""
        scene = self.scene_base.copy()
        scene[self.axes] = point
        return scene

    def any_alive(self) -> bool:
        """Whether any controller still steps."""
        return any(arm.alive for arm in self.arms)

    def advance(self, count: int, deadline: float) -> int:
        """Run up to ``count`` steps of the live controllers; stop early at ``deadline``."""
        path, dt, clock = self.path, self.dt, self._clock
        arms = [arm for arm in self.arms if arm.alive]
        done = 0
        while done < count and arms:
            k = self.step
            target = path.position(k * dt)
            if k % self.recorder.every == 0:
                self.record(k * dt, target)
            for arm in arms:
                if arm.batch_count == arm.batch.shape[0]:
                    arm.fold(self.band, self.n, self.task_view.weights)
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
            self.step += 1
            done += 1
            if done % 8 == 0 and clock() > deadline:
                break
        # The batches are folded when full and before a snapshot or a download reads the run's
        # worst margin (publishing, recorded_run): once per tick would cost more than the steps.
        return done

    def fold_all(self) -> None:
        """Fold every arm's batch into its worst margin and task drift (before anything reads them)."""
        for arm in self.arms:
            arm.fold(self.band, self.n, self.task_view.weights)

    def _failure_hint(self) -> str:
        hints = []
        n, m = self.n, self.kinematics.task_dim
        rows = self.task_view.A.shape[0]
        if m + rows >= n:
            hints.append(f"with n = {n} joints, tracking (m = {m}) and the layer-4 task ({rows} row) leave no "
                         "freedom to respect the limits: set the task to none, widen the band or take more joints")
        if self._target_path:
            hints.append(f"the dragged target is kept within {REACH_FRACTION:g} × reach, but it may still be out of "
                         "reach with every joint inside its band (FLTVE then has no exact solution), or it moved too fast")
        return "".join(f"; {hint}" for hint in hints)

    def record(self, t: float, target: np.ndarray) -> None:
        """Record every controller at t (the state before the step from t)."""
        lower, upper = self.band.bounds(t)
        self.recorder.record(t, target, lower, upper, [arm.controller.state for arm in self.arms],
                             self.task_view.weights)

    def snapshot(self, settings: LabSettings, **published) -> LabSnapshot:
        """The run as it stands, for the page: the arms, the target and the band at the current
        time (stored as :attr:`lower`, :attr:`upper`); ``published`` holds the fields the engine
        keeps (version, epoch, history, stats, target_clamped, message)."""
        t = self.step * settings.dt
        target = self.path.position(t)
        self.lower, self.upper = self.band.bounds(t)
        arms = tuple(arm.view(self.kinematics, self.n, self.lower, self.upper, self.task_view, self.tolerance, target)
                     for arm in self.arms)
        return LabSnapshot(settings=settings, step=self.step, time=t, target=target, target_scene=self.to_scene(target),
                           lower=self.lower.copy(), upper=self.upper.copy(), arms=arms, path_curve=self.path_curve,
                           robot=self.robot_view, task=self.task_view, **published)

    def recorded_run(self, settings: LabSettings, path_scale: float) -> RecordedRun:
        """The recorded window at full resolution, for a download: each controller's
        :class:`~fltve_lab.run.results.RunResult`, as a headless run of its config has one
        (how they differ: :func:`~fltve_lab.lab.snapshot.export_zip`)."""
        self.fold_all()
        time, desired, lower, upper = self.recorder.shared_columns()
        ran = self.step * settings.dt  # the settings line's duration: what the lab ran (none yet: the config's)
        results = []
        for index, arm in enumerate(self.arms):
            columns = self.recorder.arm_columns(index, arm.name == "fltve")
            errors = columns.pop("error")[1:]
            sampled = (compute_metrics(columns["q"], lower, upper, errors, reference_sum=float(np.sum(self.q0)))
                       if time.size else None)
            metrics = RunMetrics(
                steps=arm.controller.step_index,
                steady_error_median=sampled.steady_error_median if sampled else math.nan,
                steady_error_max=sampled.steady_error_max if sampled else math.nan,
                max_limit_violation=arm.max_violation,  # every step since t₀, not only the samples
                max_posture_drift=arm.max_drift,
            )
            results.append(RunResult(
                config=replace(self.configs[arm.name], duration=ran) if ran else self.configs[arm.name],
                robot_name=self.robot.name, time=time, lower=lower, upper=upper, desired=desired,
                **columns, errors=errors, metrics=metrics,
                wall_s=math.nan, step_us=math.nan,  # the lab's stepping is every controller's and its bookkeeping's
                failure=arm.failure,
            ))
        return RecordedRun(settings=settings, steps=self.step, robot_name=self.robot.name, path_scale=path_scale,
                           q0=self.q0.copy(), arms=tuple(results))
