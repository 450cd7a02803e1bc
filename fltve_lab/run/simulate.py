"""Headless runs of one controller on one robot and path, no GUI: the loop that fills a
:class:`~fltve_lab.run.results.RunResult` (metrics defined in :mod:`fltve_lab.run.results`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from fltve_lab.control.controllers import FltveController
from fltve_lab.model.kinematics import end_effector_positions
from fltve_lab.model.limits import ConstantBand, JointLimits
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.run.compiled_runs import compiled_engine, planar_path, run_simulate_loop, warmup
from fltve_lab.run.budget import check_fits, footprint
from fltve_lab.run.config import RunConfig, build_controller, build_limits, build_path, initial_joints
from fltve_lab.run.cycles import cycle_metrics, path_period
from fltve_lab.run.results import RunResult, compute_metrics

__all__ = ["check_memory", "sample_bounds", "simulate"]


def check_memory(config: RunConfig, robot: Robot, *, write_trace: bool = False) -> None:
    """Refuse, before any allocation, a run whose traces would not fit (:mod:`fltve_lab.run.budget`).

    Raises:
        ConfigurationError: The estimate, the budget and the longest duration that fits.
    """
    n, m = robot.kinematics.n_joints, robot.kinematics.task_dim
    state_size = 3 * n if config.algorithm == "fltve" else n
    check_fits(footprint(config.steps, n, m, state_size, write_trace=write_trace), duration=config.duration, dt=config.dt)


def sample_bounds(limits: JointLimits, times: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(q⁻(t_k), q⁺(t_k)) for all t_k, each of shape (K, n); a constant band is broadcast."""
    if isinstance(limits, ConstantBand):
        lower, upper = limits.bounds(0.0)
        return np.broadcast_to(lower, (times.size, n)).copy(), np.broadcast_to(upper, (times.size, n)).copy()
    lower = np.empty((times.size, n))
    upper = np.empty((times.size, n))
    for k, t in enumerate(times):
        lower[k], upper[k] = limits.bounds(t)
    return lower, upper


def simulate(
    config: RunConfig,
    *,
    robot: Robot | None = None,
    progress: Callable[[int, int], None] | None = None,
    compiled: bool = True,
    history: tuple[np.ndarray | None, np.ndarray | None] | None = None,
) -> RunResult:
    """Run one experiment headless, compiled where :func:`~fltve_lab.run.compiled_runs.compiled_engine`
    covers the settings, else per step: the two loops of :func:`~fltve_lab.run.compiled_runs.run_simulate_loop`
    give the same result.

    Timing: ``wall_s`` is the stepping alone (kernels are loaded before it); ``step_us`` is the median
    of :attr:`~fltve_lab.run.compiled_runs.CompiledLoop.step_times` (one compiled chunk per progress
    report, so without ``progress`` it is wall_s / K where the whole run is compiled).

    Args:
        config: The settings.
        robot: A loaded robot (saves reloading in sweeps); by default ``load_robot(config.robot)``.
        progress: Called as progress(k, K) every K/200 steps and at the end.
        compiled: Use the compiled loop where it covers the settings (False: always per step,
            e.g. to compare the two).
        history: (past states, past targets) to start from instead of the start-up rule
            (:meth:`~fltve_lab.control.controllers.MultistepController.prime`), e.g.
            :func:`fltve_lab.run.reference.continuous_history`; None: ``config.startup``.

    Returns:
        The traces and metrics. A run that diverges stops there: ``failure`` says when and why
        and the traces end at the last good state.

    Raises:
        ConfigurationError: Bad settings for this robot, or traces that would not fit in memory
            (:func:`check_memory`, before anything is allocated).
    """
    if robot is None:
        robot = load_robot(config.robot, config.ee_frame, config.axes)
    check_memory(config, robot)
    q0 = initial_joints(config, robot)
    controller = build_controller(config, robot, q0)
    if history is not None:
        controller.prime(*history)
    path = build_path(config, robot, q0)
    band = build_limits(config, q0)
    kinematics = robot.kinematics
    steps = config.steps
    n, m = kinematics.n_joints, kinematics.task_dim
    is_fltve = isinstance(controller, FltveController)

    states = np.empty((steps + 1, controller.state.size))
    desired = np.empty((steps + 1, m))
    states[0] = controller.state
    desired[0] = path.position(0.0)
    report_every = max(1, steps // 200)
    engine = compiled_engine(controller) if compiled else None
    planar = planar_path(path, m) if engine is not None else None
    warmup()  # load the compiled kernels now, not inside the timed loop
    done, failure, wall_s, step_times = run_simulate_loop(
        controller, engine, path, planar, states, desired, steps, progress, report_every
    )
    if progress is not None:
        progress(done, steps)

    states = states[: done + 1]
    desired = desired[: done + 1]
    time = np.arange(done + 1) * config.dt
    q = states[:, :n]
    actual = end_effector_positions(kinematics, q)
    errors = np.linalg.norm(actual[1:] - desired[1:], axis=1)
    lower, upper = sample_bounds(band, time, n)
    return RunResult(
        config=config,
        robot_name=robot.name,
        time=time,
        q=q,
        slack_upper=states[:, n : 2 * n] if is_fltve else None,
        slack_lower=states[:, 2 * n :] if is_fltve else None,
        lower=lower,
        upper=upper,
        desired=desired,
        actual=actual,
        errors=errors,
        metrics=compute_metrics(q, lower, upper, errors),
        wall_s=wall_s,
        step_us=float(np.median(step_times) * 1e6) if done else float("nan"),
        failure=failure,
        cycles=cycle_metrics(q, config.dt, path_period(path)),
    )
