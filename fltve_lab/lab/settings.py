"""What the user can set in the lab, validated once, as an immutable snapshot.

GUI callbacks never touch a controller: they submit a new :class:`LabSettings` to the engine,
which applies it between two steps. Which fields restart the run from q(t₀) is stated here once
(:data:`RESTART_FIELDS`); every other field applies at the next step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from fltve_lab.errors import ConfigurationError, check_choice
from fltve_lab.formulas import FORMULAS
from fltve_lab.model.disturbances import DISTURBANCE_FIELDS, DisturbanceSettings
from fltve_lab.model.limits import LIMIT_CHOICES
from fltve_lab.model.paths import PATH_CHOICES
from fltve_lab.model.tasks import make_task, task_preset

__all__ = ["LabSettings", "LAB_PATHS", "TARGET_PATH", "DT_CHOICES", "RESTART_FIELDS", "HOME_GAIN_MAX", "BASELINES",
           "default_width_deg"]

TARGET_PATH = "target"
"""Path name of the draggable target (the gizmo's position is l_d(t))."""

LAB_PATHS: tuple[str, ...] = tuple(dict.fromkeys((*PATH_CHOICES, TARGET_PATH)))
"""Paths the lab offers: the core's named paths, the draggable target among them."""

DT_CHOICES: tuple[float, ...] = (0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
"""Sampling gaps ι (s) offered in the page; the paper uses 0.1, 0.01 and 0.001."""

BASELINES: dict[str, tuple[str, ...]] = {
    "conventional": ("conventional",),
    "qp": ("qp",),
    "both": ("conventional", "qp"),
}
"""The baseline(s) shown next to FLTVE: the paper's conventional (19), QP-based IK on pink
(:mod:`fltve_lab.control.qp_ik`), or both; the value lists the controllers (``RunConfig.algorithm``)."""

HOME_GAIN_MAX = 2.0
"""Largest home gain c (1/s) the lab accepts: a fifth of the paper's λ = 10/s (the pull is meant
to be slow beside the tracking; 0.1/s keeps the paper's band over 20 periods)."""

RESTART_FIELDS = ("dt", "width_deg", "path", "robot", "limits", "formula", "baseline")
"""A change restarts every controller from q(t₀): ι, the limit width and shape, the path, the
robot, FLTVE's formula, the baseline(s) (so all arms start together). The other fields apply at
the next step: λ (controller.gain = λι), the layer-4 task (controller.task), FLTVE's home gain
(controller.home_gain), the disturbances (controller.disturbance, a fresh seeded one), playback."""


def default_width_deg(planar: bool) -> float:
    """The limit width (degrees) the lab starts a robot with: 15° planar (the paper's π/12), 30°
    spatial (wide enough for the paper's path on arm7, panda, the UR arms, xarm7 and z1 with and
    without the posture task; measured, see the lab tests)."""
    return 15.0 if planar else 30.0


@dataclass(frozen=True)
class LabSettings(DisturbanceSettings):
    """One consistent set of lab parameters.

    Args:
        lam: λ in 1/s; the controllers use h = λι. The paper's h = 0.1 at ι = 0.01 s is λ = 10.
        dt: Sampling gap ι in seconds.
        width_deg: Half width of the joint band q(t₀) ± width, degrees (paper: 15°).
        posture: Layer 4 keeps the joint sum (A = [1 … 1], B = 0, d = 0), FLTVE and QP IK (the
            conventional controller has no layer 4); used when ``task`` is None.
        path: One of :data:`LAB_PATHS` ("target": drag the gizmo).
        speed: Playback speed, simulated seconds per wall-clock second.
        playing: Whether simulated time advances with the wall clock.
        robot: Robot name (:func:`fltve_lab.model.robots.load_robot`); None: the engine's own robot.
        task: Layer-4 preset "lock:K" or "couple:I,J" (1-based joints); None follows
            ``posture``. "posture" and "none" are stored as ``posture`` with ``task`` None.
        limits: Band shape q±(t): "constant", "shrinking" (±w to ±w/2, τ = 10 s) or
            "oscillating" (centre ± w/3, period 20 s); see :func:`fltve_lab.model.limits.make_limits`.
        formula: FLTVE's discretisation formula, a key of :data:`fltve_lab.formulas.FORMULAS`
            (the conventional controller keeps its own (19)).
        joint_noise_std, nu_noise_std, nu_constant, nu_periodic_amplitude, nu_periodic_period,
            seed: σ_q, σ_ν, c, a, P and the seed of the noise, declared and checked by
            :class:`~fltve_lab.model.disturbances.DisturbanceSettings`.
        home_gain: c in 1/s of FLTVE's repeatable variant, pulling the self-motion toward q(t₀),
            in [0, :data:`HOME_GAIN_MAX`]; 0 is the paper's minimum-norm step.
        baseline: Which baseline(s) run next to FLTVE, a key of :data:`BASELINES`.

    Raises:
        ConfigurationError: A value is out of range; the message names it and the valid range.
    """

    lam: float = 10.0
    dt: float = 0.01
    width_deg: float = 15.0
    posture: bool = True
    path: str = "paper"
    speed: float = 1.0
    playing: bool = False
    robot: str | None = None
    task: str | None = None
    limits: str = "constant"
    formula: str = "paper"
    home_gain: float = 0.0
    baseline: str = "conventional"

    def __post_init__(self) -> None:
        super().__post_init__()
        for name, value, low, high in (
            ("λ (1/s)", self.lam, 0.0, 1e4),
            ("sampling gap ι (s)", self.dt, 0.0, 1.0),
            ("limit width (degrees)", self.width_deg, 0.0, 180.0),
            ("playback speed", self.speed, 0.0, 100.0),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low < value <= high):
                raise ConfigurationError(f"{name} must be in ({low:g}, {high:g}], got {value!r}")
        if not (isinstance(self.home_gain, (int, float)) and not isinstance(self.home_gain, bool)
                and math.isfinite(self.home_gain) and 0 <= self.home_gain <= HOME_GAIN_MAX):
            raise ConfigurationError(f"home gain c (1/s) must be in [0, {HOME_GAIN_MAX:g}], got {self.home_gain!r}")
        object.__setattr__(self, "home_gain", float(self.home_gain))
        check_choice("path", self.path, LAB_PATHS)
        check_choice("limits", self.limits, LIMIT_CHOICES)
        check_choice("baseline", self.baseline, BASELINES)
        check_choice("formula", self.formula, FORMULAS)
        if self.robot is not None and not (isinstance(self.robot, str) and self.robot):
            raise ConfigurationError(f"robot must be a robot name, got {self.robot!r}")
        if self.task is not None:
            make_task(self.task)  # raises with the valid choices
            if self.task in ("posture", "none"):
                object.__setattr__(self, "posture", self.task == "posture")
                object.__setattr__(self, "task", None)
        object.__setattr__(self, "posture", bool(self.posture))
        object.__setattr__(self, "playing", bool(self.playing))

    @property
    def gain(self) -> float:
        """h = λι (dimensionless), what the discrete controllers use."""
        return self.lam * self.dt

    @property
    def algorithms(self) -> tuple[str, ...]:
        """The controllers that run, FLTVE first: ("fltve", *the baseline's)."""
        return ("fltve", *BASELINES[self.baseline])

    @property
    def task_name(self) -> str:
        """The layer-4 preset in force: "posture", "none", "lock:K" or "couple:I,J"."""
        return task_preset(self.task, self.posture)

    def with_(self, **changes) -> "LabSettings":
        """A validated copy with some fields changed.

        Raises:
            ConfigurationError: Unknown field name (lists the valid ones) or invalid value.
        """
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise ConfigurationError(f"unknown lab setting(s) {unknown}; valid: {', '.join(sorted(known))}")
        return replace(self, **changes)

    def needs_restart(self, other: "LabSettings") -> bool:
        """Whether going from ``self`` to ``other`` changes a :data:`RESTART_FIELDS` field."""
        return any(getattr(self, name) != getattr(other, name) for name in RESTART_FIELDS)

    def noise_changed(self, other: "LabSettings") -> bool:
        """Whether going from ``self`` to ``other`` changes a disturbance field (``DISTURBANCE_FIELDS``)."""
        return any(getattr(self, name) != getattr(other, name) for name in DISTURBANCE_FIELDS)
