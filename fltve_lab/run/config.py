"""The settings of one run (:class:`RunConfig`, the paper's Section V by default) and the pieces built
from them: q(t₀), l_d(t), the band q^±, the layer-4 task and the controller. simulate(), the continuous
reference (10), the sweeps and the lab all build their runs here, so a setting means the same in each.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from fltve_lab.control.controllers import (
    QP_BACKENDS,
    SOLVERS,
    STARTUPS,
    ConventionalController,
    FltveController,
    MultistepController,
    check_home_gain,
)
from fltve_lab.errors import ConfigurationError, check_choice
from fltve_lab.formulas import CONVENTIONAL, EULER, PAPER, get_formula
from fltve_lab.model.disturbances import DISTURBANCE_FIELDS, DisturbanceSettings
from fltve_lab.model.limits import LIMIT_CHOICES, JointLimits, make_limits
from fltve_lab.model.paths import PATH_CHOICES, Path, make_path, spatial_plane
from fltve_lab.model.robots import Robot
from fltve_lab.model.tasks import LinearTask, make_task, task_preset

__all__ = [
    "ALGORITHMS",
    "RunConfig",
    "build_controller",
    "build_limits",
    "build_path",
    "build_task",
    "initial_joints",
    "reach",
]


ALGORITHMS = ("fltve", "conventional", "qp")
"""fltve = algorithm (18), conventional = algorithm (19), qp = QP-based differential IK on pink
(:mod:`fltve_lab.control.qp_ik`)."""


@dataclass(frozen=True)
class RunConfig(DisturbanceSettings):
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
        joint_noise_std, nu_noise_std, nu_constant, nu_periodic_amplitude, nu_periodic_period,
            seed: σ_q, σ_ν, c, a, P and the seed of the noise, declared and checked by
            :class:`~fltve_lab.model.disturbances.DisturbanceSettings`.
        slack0: γ(t₀) = θ(t₀) of the FLTVE slacks (the paper: 1).
        home_gain: c in 1/s of FLTVE's repeatable variant, ż = ż_b + W⁺(ν − W ż_b) with
            ż_b = [−c (q − q(t₀)); 0; 0]; 0 is the paper's minimum-norm step. FLTVE only.
        qp_backend: QP IK's qpsolvers backend, one of :data:`fltve_lab.control.controllers.QP_BACKENDS`.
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
    slack0: float = 1.0
    home_gain: float = 0.0
    qp_backend: str = "daqp"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice("algorithm", self.algorithm, ALGORITHMS)
        for name, value in (("sampling gap --dt (s)", self.dt), ("--duration (s)", self.duration), ("gain --h", self.gain)):
            if not (np.isfinite(value) and value > 0):
                raise ConfigurationError(f"{name} must be a positive number, got {value}")
        if self.duration < self.dt:
            raise ConfigurationError(f"--duration ({self.duration} s) must be at least one sampling gap ({self.dt} s)")
        if not (np.isfinite(self.width_deg) and 0 <= self.width_deg <= 180):
            raise ConfigurationError(f"--width-deg must be between 0 and 180 degrees, got {self.width_deg}")
        check_choice("path", self.path, PATH_CHOICES)
        check_choice("solver", self.solver, SOLVERS)
        check_choice("start-up", self.startup, STARTUPS)
        if self.formula is not None:
            get_formula(self.formula)
            if self.algorithm == "qp" and self.formula != EULER.name:
                raise ConfigurationError(
                    f"--formula {self.formula} does not apply to qp: QP IK is a one-step (euler) method; omit --formula"
                )
        check_choice("QP backend", self.qp_backend, QP_BACKENDS)
        check_choice("limits", self.limits, LIMIT_CHOICES)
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
        return task_preset(self.task, self.posture)

    def with_(self, **changes) -> "RunConfig":
        """A copy with some settings changed (validated again)."""
        return replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-friendly settings, with λ = h/ι added; the noise fields after ``axes``, where the JSON has them."""
        own = asdict(self)
        noise = {name: own.pop(name) for name in DISTURBANCE_FIELDS}
        keys = list(own)
        after_axes = keys.index("axes") + 1
        settings = {**{k: own[k] for k in keys[:after_axes]}, **noise, **{k: own[k] for k in keys[after_axes:]}}
        return {**settings, "lam": self.gain / self.dt, "formula": self.formula_name, "task": self.task_name}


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
    shared = {"dt": config.dt, "gain": config.gain, "disturbance": config.disturbance()}
    if config.algorithm == "conventional":
        return ConventionalController(robot.kinematics, q0, formula=config.formula_name, startup=config.startup, **shared)
    banded = {"limits": build_limits(config, q0), "task": build_task(config, robot), **shared}
    if config.algorithm == "qp":
        from fltve_lab.control.qp_ik import QpIkController  # deferred: pink and its QP solvers add ~0.2 s to every run

        return QpIkController(robot.kinematics, q0, qp_backend=config.qp_backend, **banded)
    return FltveController(
        robot.kinematics,
        q0,
        formula=config.formula_name,
        solver=config.solver,
        startup=config.startup,
        slack0=config.slack0,
        home_gain=config.home_gain,
        **banded,
    )
