"""What the user can set in the lab, validated once, as an immutable snapshot.

GUI callbacks never touch a controller: they submit a new :class:`LabSettings` to the engine,
which applies it between two steps. Which fields apply at once and which restart the run from
q(t₀) is stated here once (:data:`LIVE_FIELDS`, :data:`RESTART_FIELDS`) and shown in the page.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from fltve_lab.errors import ConfigurationError
from fltve_lab.paths import PATH_CHOICES

__all__ = [
    "LabSettings",
    "LAB_PATHS",
    "TARGET_PATH",
    "DT_CHOICES",
    "LIVE_FIELDS",
    "RESTART_FIELDS",
]

TARGET_PATH = "target"
"""Path name of the draggable target (the gizmo's position is l_d(t))."""

LAB_PATHS: tuple[str, ...] = (*PATH_CHOICES, TARGET_PATH)
"""Paths the lab offers: the core's named paths plus the draggable target."""

DT_CHOICES: tuple[float, ...] = (0.1, 0.05, 0.02, 0.01, 0.005, 0.002, 0.001)
"""Sampling gaps ι (s) offered in the page; the paper uses 0.1, 0.01 and 0.001."""

LIVE_FIELDS = ("lam", "posture", "speed", "playing")
"""Applied at the next step: λ (as controller.gain = λι), the posture task, playback."""

RESTART_FIELDS = ("dt", "width_deg", "path")
"""A change restarts both controllers from q(t₀): ι, the limit width, the path."""


@dataclass(frozen=True)
class LabSettings:
    """One consistent set of lab parameters.

    Args:
        lam: λ in 1/s; the controllers use h = λι. The paper's h = 0.1 at ι = 0.01 s is λ = 10.
        dt: Sampling gap ι in seconds.
        width_deg: Half width of the joint band q(t₀) ± width, degrees (paper: 15°).
        posture: Layer 4 (joint sum constant, A = [1 … 1], B = 0, d = 0) on or off. FLTVE only.
        path: "paper", "circle" or "target" (drag the gizmo).
        speed: Playback speed, simulated seconds per wall-clock second.
        playing: Whether simulated time advances with the wall clock.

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

    def __post_init__(self) -> None:
        for name, value, low, high in (
            ("λ (1/s)", self.lam, 0.0, 1e4),
            ("sampling gap ι (s)", self.dt, 0.0, 1.0),
            ("limit width (degrees)", self.width_deg, 0.0, 180.0),
            ("playback speed", self.speed, 0.0, 100.0),
        ):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and low < value <= high):
                raise ConfigurationError(f"{name} must be in ({low:g}, {high:g}], got {value!r}")
        if self.path not in LAB_PATHS:
            raise ConfigurationError(f"unknown path {self.path!r}; choose one of: {', '.join(LAB_PATHS)}")
        object.__setattr__(self, "posture", bool(self.posture))
        object.__setattr__(self, "playing", bool(self.playing))

    @property
    def gain(self) -> float:
        """h = λι (dimensionless), what the discrete controllers use."""
        return self.lam * self.dt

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
