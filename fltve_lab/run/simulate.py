"""Headless runs of one controller on one robot and path: traces and metrics, no GUI.

A run of duration T at sampling gap ι takes K = round(T/ι) steps. After step k (k = 0 … K−1)
the tracking error is e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖, the paper's Fig. 4 quantity.
The metrics (:class:`RunMetrics`) are defined as follows:

* ``steady_error_median`` / ``steady_error_max``: median and max of the last half of the K errors;
* ``max_limit_violation``: max over k = 0 … K and joints of max(q − q⁺, q⁻ − q); positive means
  a joint left its band, negative is the closest approach (the worst margin);
* ``max_posture_drift``: max_k |Σq(t_k) − Σq(t₀)|, the last link's angle drift of a planar arm.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path as FilePath
from typing import NamedTuple

import numpy as np

from fltve_lab.run.budget import check_fits, footprint
from fltve_lab.control.controllers import (
    SOLVERS,
    STARTUPS,
    ConventionalController,
    check_home_gain,
    FltveController,
    MultistepController,
)
from fltve_lab.run.cycles import CycleMetrics, cycle_metrics, path_period
from fltve_lab.model.disturbances import Disturbance
from fltve_lab.errors import ConfigurationError, DivergenceError
from fltve_lab.fast.runs import compiled_engine, path_spec, run_simulate_loop
from fltve_lab.formulas import CONVENTIONAL, EULER, PAPER, get_formula
from fltve_lab.model.limits import LIMIT_CHOICES, ConstantBand, JointLimits, make_limits
from fltve_lab.model.paths import PATH_CHOICES, Path, make_path, spatial_plane
from fltve_lab.model.robots import Robot, load_robot
from fltve_lab.model.tasks import LinearTask, make_task
from fltve_lab.run.warmup import warmup

QP_BACKEND_NAMES = ("daqp", "proxqp")
"""Kept equal to :data:`fltve_lab.control.qp_ik.QP_BACKENDS` (tested) so that checking a setting does
not import pink."""

__all__ = [
    "ALGORITHMS",
    "RunConfig",
    "RunMetrics",
    "RunResult",
    "build_controller",
    "build_path",
    "check_memory",
    "compute_metrics",
    "simulate",
    "save_trace",
]

ALGORITHMS = ("fltve", "conventional", "qp")
"""fltve = algorithm (18), conventional = algorithm (19), qp = QP-based differential IK on pink
(:mod:`fltve_lab.control.qp_ik`)."""


@dataclass(frozen=True)
class RunConfig:
    """Settings of one run; the defaults are the paper's Section V experiment.

    Args:
        algorithm: "fltve" (algorithm 18), "conventional" (algorithm 19) or "qp" (QP-based IK).
        dt: Sampling gap ι in seconds.
        gain: h = λι (dimensionless); the paper uses 0.1.
        width_deg: Half width of the joint band q(t₀) ± width, degrees (paper: 15° = π/12).
        posture: Layer 4 on (joint sum constant) or off. FLTVE and QP IK (the conventional
            controller has no layer 4).
        path: Desired path name, one of :data:`fltve_lab.model.paths.PATH_CHOICES`.
        duration: Run length T in seconds (paper: 80 s).
        q0: q(t₀) in radians; None uses the robot's default (the paper's for planar6).
        robot: Robot name or URDF path (see :func:`fltve_lab.model.robots.load_robot`).
        ee_frame: End-effector frame for a URDF robot.
        formula: Discretisation formula name; None uses the algorithm's own (QP IK is
            one-step, "euler", and takes no other).
        solver: FLTVE's W⁺ν solver, "structured" or "pinv".
        startup: Multistep start-up, "rest" or "euler".
        path_scale: Size of the path relative to the paper's (spatial arms: also scaled to reach).
        task: Layer-4 preset ("posture", "lock:K", "couple:I,J", "none"); None follows ``posture``.
        limits: Band shape, one of :data:`fltve_lab.model.limits.LIMIT_CHOICES`.
        axes: Tracked axes of a URDF robot ("xy", "xyz", ...); None: the robot's default.
        joint_noise_std: σ_q of measurement noise on the joints, radians.
        nu_noise_std: σ_ν of white noise on ν.
        nu_constant: Constant disturbance added to ν.
        nu_periodic_amplitude: Amplitude of a sinusoidal disturbance on ν.
        nu_periodic_period: Its period, seconds.
        seed: Seed of the noise.
        slack0: γ(t₀) = θ(t₀) of the FLTVE slacks (the paper: 1).
        home_gain: c in 1/s of FLTVE's repeatable variant, ż = ż_b + W⁺(ν − W ż_b) with
            ż_b = [−c (q − q(t₀)); 0; 0]; 0 is the paper's minimum-norm step. FLTVE only.
        qp_backend: QP IK's qpsolvers backend, one of :data:`fltve_lab.control.qp_ik.QP_BACKENDS`.
    """

    algorithm: str = "fltve"
    dt: float = 0.01
    gain: float = 0.1
    width_deg: float = 15.0
    posture: bool = True
    path: str = "paper"
    duration: float = 80.0
    q0: tuple[float, ...] | None = None
    robot: str = "planar6"
    ee_frame: str | None = None
    formula: str | None = None
    solver: str = "structured"
    startup: str = "rest"
    path_scale: float = 1.0
    task: str | None = None
    limits: str = "constant"
    axes: str | None = None
    joint_noise_std: float = 0.0
    nu_noise_std: float = 0.0
    nu_constant: float = 0.0
    nu_periodic_amplitude: float = 0.0
    nu_periodic_period: float = 10.0
    seed: int = 0
    slack0: float = 1.0
    home_gain: float = 0.0
    qp_backend: str = "daqp"

    def __post_init__(self) -> None:
        if self.algorithm not in ALGORITHMS:
            raise ConfigurationError(
                f"unknown algorithm {self.algorithm!r}; choose one of: {', '.join(ALGORITHMS)}"
            )
        for name, value in (("sampling gap --dt (s)", self.dt), ("--duration (s)", self.duration), ("gain --h", self.gain)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a positive number, got {value}")
        if self.duration < self.dt:
            raise ConfigurationError(f"--duration ({self.duration} s) must be at least one sampling gap ({self.dt} s)")
        if not (np.isfinite(self.width_deg) and 0 <= self.width_deg <= 180):
            raise ConfigurationError(f"--width-deg must be between 0 and 180 degrees, got {self.width_deg}")
        if self.path not in PATH_CHOICES:
            raise ConfigurationError(f"unknown path {self.path!r}; choose one of: {', '.join(PATH_CHOICES)}")
        if self.solver not in SOLVERS:
            raise ConfigurationError(f"unknown solver {self.solver!r}; choose one of: {', '.join(SOLVERS)}")
        if self.startup not in STARTUPS:
            raise ConfigurationError(f"unknown start-up {self.startup!r}; choose one of: {', '.join(STARTUPS)}")
        if self.formula is not None:
            get_formula(self.formula)
            if self.algorithm == "qp" and self.formula != EULER.name:
                raise ConfigurationError(
                    f"--formula {self.formula} does not apply to qp: QP IK is a one-step (euler) method; omit --formula"
                )
        if self.qp_backend not in QP_BACKEND_NAMES:
            raise ConfigurationError(
                f"unknown QP backend {self.qp_backend!r}; choose one of: {', '.join(QP_BACKEND_NAMES)}"
            )
        if self.limits not in LIMIT_CHOICES:
            raise ConfigurationError(f"unknown limits {self.limits!r}; choose one of: {', '.join(LIMIT_CHOICES)}")
        object.__setattr__(self, "home_gain", check_home_gain(self.home_gain))
        if self.home_gain != 0 and self.algorithm != "fltve":
            raise ConfigurationError(
                f"--home-gain {self.home_gain:g} (1/s) pulls FLTVE's self-motion; the {self.algorithm} algorithm has none (use 0)"
            )
        if not np.isfinite(self.slack0):
            raise ConfigurationError(f"slack0 must be finite, got {self.slack0}")
        if not (np.isfinite(self.path_scale) and self.path_scale > 0):
            raise ConfigurationError(f"--path-scale must be positive, got {self.path_scale}")
        make_task(self.task_name)
        self.disturbance()
        if self.q0 is not None:
            q0 = np.asarray(self.q0, dtype=float)
            if q0.ndim != 1 or not np.all(np.isfinite(q0)):
                raise ConfigurationError("--q0 must be finite joint angles in radians")
            object.__setattr__(self, "q0", tuple(float(v) for v in q0))

    @property
    def steps(self) -> int:
        """K = round(T/ι)."""
        return int(round(self.duration / self.dt))

    @property
    def formula_name(self) -> str:
        """The formula actually used: the configured one or the algorithm's own."""
        if self.formula is not None:
            return self.formula
        return {"fltve": PAPER.name, "conventional": CONVENTIONAL.name, "qp": EULER.name}[self.algorithm]

    @property
    def task_name(self) -> str:
        """The layer-4 preset actually used."""
        if self.task is not None:
            return self.task
        return "posture" if self.posture else "none"

    def disturbance(self) -> Disturbance | None:
        """A fresh :class:`Disturbance` for these settings, or None when there is none."""
        disturbance = Disturbance(
            joint_noise_std=self.joint_noise_std,
            nu_noise_std=self.nu_noise_std,
            nu_constant=self.nu_constant,
            nu_periodic_amplitude=self.nu_periodic_amplitude,
            nu_periodic_period=self.nu_periodic_period,
            seed=self.seed,
        )
        return disturbance if disturbance.active else None

    def with_(self, **changes) -> "RunConfig":
        """A copy with some settings changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-friendly settings, with λ = h/ι added."""
        settings = asdict(self)
        settings["lam"] = self.gain / self.dt
        settings["formula"] = self.formula_name
        settings["task"] = self.task_name
        return settings


class RunMetrics(NamedTuple):
    """Summary of a run (see the module docstring for definitions)."""

    steps: int
    steady_error_median: float
    steady_error_max: float
    max_limit_violation: float
    max_posture_drift: float


@dataclass
class RunResult:
    """Traces of a run, all sampled at t_k = k ι for k = 0 … K (errors: k = 1 … K).

    Attributes:
        config: The settings.
        robot_name: The robot's name.
        time: t_k, shape (K+1,), seconds.
        q: Joint angles, shape (K+1, n), radians.
        slack_upper: γ(t_k), shape (K+1, n), or None for the conventional controller.
        slack_lower: θ(t_k), shape (K+1, n), or None.
        lower: q⁻(t_k), shape (K+1, n).
        upper: q⁺(t_k), shape (K+1, n).
        desired: l_d(t_k), shape (K+1, m).
        actual: f(q(t_k)), shape (K+1, m).
        errors: e_k = ‖f(q(t_{k+1})) − l_d(t_{k+1})‖, shape (K,).
        metrics: :class:`RunMetrics`.
        wall_s: Wall time of the stepping loop alone, seconds.
        step_us: Median wall time of one controller step, microseconds.
        failure: None, or why the run stopped early (the traces end at the last good state).
        cycles: Completed periods of a periodic path and the joint change over the last one
            (:mod:`fltve_lab.run.cycles`); both None for a path without a period.
    """

    config: RunConfig
    robot_name: str
    time: np.ndarray
    q: np.ndarray
    slack_upper: np.ndarray | None
    slack_lower: np.ndarray | None
    lower: np.ndarray
    upper: np.ndarray
    desired: np.ndarray
    actual: np.ndarray
    errors: np.ndarray
    metrics: RunMetrics
    wall_s: float
    step_us: float
    failure: str | None = None
    cycles: CycleMetrics = CycleMetrics(None, None)

    def summary(self) -> dict:
        """Settings and metrics as one JSON-friendly dict (the `run --json` object)."""
        out = {"settings": self.config.to_dict(), "robot": self.robot_name}
        out.update({k: _json_number(v) for k, v in self.metrics._asdict().items()})
        # Strict JSON: a run that failed at its first step has NaN timings/metrics, sent as null.
        out["wall_s"] = _json_number(self.wall_s)
        out["step_us"] = _json_number(self.step_us)
        out["failure"] = self.failure
        out["cycles"] = self.cycles.cycles
        out["cycle_change"] = None if self.cycles.cycle_change is None else _json_number(self.cycles.cycle_change)
        return out


def _json_number(value):
    if isinstance(value, (int, np.integer)):
        return int(value)
    value = float(value)
    return value if np.isfinite(value) else None


def compute_metrics(
    q: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    errors: np.ndarray,
    *,
    reference_sum: float | None = None,
) -> RunMetrics:
    """Metrics of a run from its traces (definitions in the module docstring).

    Args:
        q: q(t_k), shape (K+1, n).
        lower: q⁻(t_k), shape (K+1, n).
        upper: q⁺(t_k), shape (K+1, n).
        errors: e_k, shape (K,).
        reference_sum: Σq(t₀) for the posture drift; None takes the first row of ``q`` (a
            caller with a window of a longer run passes the run's own).
    """
    steps = len(errors)
    steady = errors[steps // 2 :] if steps else np.array([np.nan])
    violation = np.maximum(q - upper, lower - q)
    joint_sum = q.sum(axis=1)
    reference = joint_sum[0] if reference_sum is None else reference_sum
    return RunMetrics(
        steps=steps,
        steady_error_median=float(np.median(steady)),
        steady_error_max=float(np.max(steady)),
        max_limit_violation=float(np.max(violation)),
        max_posture_drift=float(np.max(np.abs(joint_sum - reference))),
    )


def check_memory(config: RunConfig, robot: Robot, *, write_trace: bool = False) -> None:
    """Refuse, before any allocation, a run whose traces would not fit (:mod:`fltve_lab.run.budget`).

    Raises:
        ConfigurationError: The estimate, the budget and the longest duration that fits.
    """
    n, m = robot.kinematics.n_joints, robot.kinematics.task_dim
    state_size = 3 * n if config.algorithm == "fltve" else n
    check_fits(footprint(config.steps, n, m, state_size, write_trace=write_trace), duration=config.duration, dt=config.dt)


def initial_joints(config: RunConfig, robot: Robot) -> np.ndarray:
    """q(t₀): the configured one (checked against the robot) or the robot's default."""
    if config.q0 is None:
        return robot.q0.copy()
    q0 = np.asarray(config.q0, dtype=float)
    n = robot.kinematics.n_joints
    if q0.shape != (n,):
        raise ConfigurationError(f"--q0 needs {n} joint angles for robot {robot.name}, got {q0.size}")
    return q0


def reach(robot: Robot, q0: np.ndarray) -> float:
    """Length of the kinematic chain at q0 (sum of the link-point distances), metres."""
    points = robot.kinematics.link_points(q0)
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def build_path(config: RunConfig, robot: Robot, q0: np.ndarray) -> Path:
    """The configured path, starting at c = f(q(t₀)).

    For a spatial arm (3 tracked axes) the curve lies in the vertical plane facing the base
    (:func:`fltve_lab.model.paths.spatial_plane`) and is scaled by reach/6 m, so that the paper's
    path keeps the proportion it has for the 6 m planar arm.
    """
    start = robot.kinematics.position(q0)
    if robot.kinematics.task_dim == 3:
        scale = config.path_scale * reach(robot, q0) / 6.0
        return make_path(config.path, start, scale=scale, basis=spatial_plane(start))
    return make_path(config.path, start, scale=config.path_scale)


def build_limits(config: RunConfig, q0: np.ndarray) -> JointLimits:
    """The configured band around q(t₀) with half width ``width_deg``."""
    return make_limits(config.limits, q0, np.deg2rad(config.width_deg))


def build_task(config: RunConfig, robot: Robot) -> LinearTask | None:
    """The configured layer-4 task, checked against the robot's joint count."""
    task = make_task(config.task_name)
    if task is not None:
        task.matrices(0.0, robot.kinematics.n_joints)
    return task


def build_controller(config: RunConfig, robot: Robot, q0: np.ndarray) -> MultistepController:
    """The configured controller at q(t₀)."""
    if config.algorithm == "qp":
        from fltve_lab.control.qp_ik import QpIkController

        return QpIkController(
            robot.kinematics,
            q0,
            dt=config.dt,
            gain=config.gain,
            limits=build_limits(config, q0),
            task=build_task(config, robot),
            qp_backend=config.qp_backend,
            disturbance=config.disturbance(),
        )
    if config.algorithm == "conventional":
        return ConventionalController(
            robot.kinematics,
            q0,
            dt=config.dt,
            gain=config.gain,
            formula=config.formula_name,
            startup=config.startup,
            disturbance=config.disturbance(),
        )
    return FltveController(
        robot.kinematics,
        q0,
        dt=config.dt,
        gain=config.gain,
        limits=build_limits(config, q0),
        task=build_task(config, robot),
        formula=config.formula_name,
        solver=config.solver,
        startup=config.startup,
        disturbance=config.disturbance(),
        slack0=config.slack0,
        home_gain=config.home_gain,
    )


def end_effector_positions(kinematics, q: np.ndarray) -> np.ndarray:
    """f(q(t_k)) for a whole trajectory q of shape (K, n); batched where the model allows."""
    if hasattr(kinematics, "positions"):
        return kinematics.positions(q)
    return np.array([kinematics.position(qk) for qk in q])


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
    """Run one experiment headless.

    Two loops give the same result. The compiled loop (:func:`fltve_lab.fast.runs.run_simulate_loop`)
    runs the whole run in one numba call per progress chunk, through the very step kernels of the
    controller's engine; it covers a planar arm (the literal solver aside) with the paper's path or
    a circle, no disturbance, and for FLTVE a constant band with the posture task or none (both
    algorithms, any formula and start-up). A step that needs the pinv/lstsq fallback or
    diverges is run through ``controller.step`` (same fallback, same failure message at the same
    step). Everything else runs the per-step Python loop around ``controller.step``.

    Timing: ``wall_s`` is the stepping alone (kernels are loaded before it). ``step_us`` is the
    median of the per-step costs: each step's own wall time in the per-step loop; in the compiled
    loop, each step counts at its chunk's wall time divided by the chunk's steps (one chunk per
    progress report, so without ``progress`` it is wall_s / K), a fallback step at its own time.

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
    spec = path_spec(path, m) if engine is not None else None
    warmup()  # load the compiled kernels now, not inside the timed loop
    done, failure, wall_s, step_times = run_simulate_loop(
        controller, engine, path, spec, states, desired, steps, progress, report_every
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


def save_trace(result: RunResult, destination: str | FilePath) -> FilePath:
    """Write a run's traces with its settings to .csv or .npz.

    CSV: a first comment line ``# settings: {json}``, then one row per t_k with columns
    t, q1…qn, lower1…, upper1…, desired_x…, actual_x…, error (the error of the step that
    reached t_k; empty at t₀), and gamma1…, theta1… for FLTVE.

    Raises:
        ConfigurationError: The suffix is neither .csv nor .npz.
    """
    destination = FilePath(destination)
    settings = json.dumps(result.summary())
    n = result.q.shape[1]
    m = result.desired.shape[1]
    axes = "xyz"[:m] if m <= 3 else [str(i) for i in range(m)]
    columns: dict[str, np.ndarray] = {"t": result.time}
    for prefix, values in (("q", result.q), ("lower", result.lower), ("upper", result.upper)):
        for i in range(n):
            columns[f"{prefix}{i + 1}"] = values[:, i]
    for prefix, values in (("desired_", result.desired), ("actual_", result.actual)):
        for i in range(m):
            columns[f"{prefix}{axes[i]}"] = values[:, i]
    columns["error"] = np.concatenate([[np.nan], result.errors])
    if result.slack_upper is not None:
        for prefix, values in (("gamma", result.slack_upper), ("theta", result.slack_lower)):
            for i in range(n):
                columns[f"{prefix}{i + 1}"] = values[:, i]
    if destination.suffix == ".npz":
        np.savez_compressed(destination, settings=np.array(settings), **columns)
    elif destination.suffix == ".csv":
        with destination.open("w", newline="") as handle:
            handle.write(f"# settings: {settings}\n")
            writer = csv.writer(handle)
            writer.writerow(columns)
            table = np.column_stack(list(columns.values()))
            for row in table:
                writer.writerow(["" if np.isnan(v) else repr(float(v)) for v in row])
    else:
        raise ConfigurationError(f"--out must end in .csv or .npz, got {destination.name!r}")
    return destination
