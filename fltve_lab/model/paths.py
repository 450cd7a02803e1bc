"""Desired end-effector paths l_d(t) and their online derivative.

A path only answers "where should the end effector be at time t"; the controller never reads the
future: l̇_d(t_k) in ν is estimated from past samples by the paper's four-point backward
difference (:class:`BackwardDifference`), not from a formula.

Planar curves are embedded in the task space with a 2 × m ``basis`` (rows u, v), so the same
curve serves a planar arm (m = 2, basis = I) and a spatial arm (m = 3, any plane).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from fltve_lab.errors import ConfigurationError, UnknownChoice
from fltve_lab.numerics.planar import circle_curve, paper_curve

__all__ = [
    "Path",
    "PaperPath",
    "CirclePath",
    "TargetPath",
    "SpatialCurvePath",
    "spatial_plane",
    "BackwardDifference",
    "PATH_CHOICES",
    "make_path",
]


class Path(Protocol):
    """A desired path l_d(t) in task space (metres), sampled online."""

    dim: int

    def position(self, t: float) -> np.ndarray:
        """l_d(t), shape (dim,)."""
        ...


@dataclass
class _CurveInPlane:
    """A curve through ``offset`` drawn in the plane spanned by the rows u, v of ``basis``."""

    offset: np.ndarray
    basis: np.ndarray | None = None
    dim: int = field(init=False)

    def __post_init__(self) -> None:
        self.offset = np.asarray(self.offset, dtype=float)
        self.dim = self.offset.shape[0]
        if self.basis is None and self.dim < 2:
            raise ConfigurationError(f"a planar curve needs a task space of dimension >= 2, got {self.dim}")
        self.basis = np.eye(2, self.dim) if self.basis is None else np.asarray(self.basis, dtype=float)
        if self.basis.shape != (2, self.dim):
            raise ConfigurationError(f"path basis must have shape (2, {self.dim}), got {self.basis.shape}")


@dataclass
class PaperPath(_CurveInPlane):
    """The paper's Section V path, exactly as printed (see DESIGN.md errata).

    l_d(t) = [(3 sin(πt/8) + 3 sin(πt/8)) cos(πt/12) / 10,
              3 (sin(πt/8)/3 + sin(πt/8)) sin(πt/12) / 10] + c

    The printed text repeats sin(πt/8) where two different terms were probably meant; we keep
    it as printed. The curve is 0 at t = 0, so c = f(q(t₀)) starts the path at the end effector.

    Args:
        offset: c, shape (m,), metres.
        scale: Multiplies the curve (1 = the paper's size); for arms of other reach.
        basis: 2 × m rows u, v spanning the curve's plane (default: the first two axes).
    """

    scale: float = 1.0

    @property
    def period(self) -> float:
        """P = 48 s: sin(πt/8) repeats every 16 s, sin and cos(πt/12) every 24 s (lcm)."""
        return PAPER_PATH_PERIOD

    def position(self, t: float) -> np.ndarray:
        u, v = paper_curve(float(t))
        return self.offset + self.scale * (u * self.basis[0] + v * self.basis[1])


@dataclass
class CirclePath(_CurveInPlane):
    """A circle through the start point: l_d(t) = c + r (cos(ωt) − 1) u + r sin(ωt) v.

    Args:
        offset, basis: c (metres) and the plane's rows u, v, as for :class:`PaperPath`.
        radius: r in metres.
        period: 2π/ω in seconds.
    """

    radius: float = 0.5
    period: float = 16.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.radius > 0 or not self.period > 0:
            raise ConfigurationError(
                f"circle radius and period must be positive, got radius={self.radius}, period={self.period}"
            )

    def position(self, t: float) -> np.ndarray:
        u, v = circle_curve(float(t), float(self.period))
        return self.offset + self.radius * (u * self.basis[0] + v * self.basis[1])


@dataclass
class SpatialCurvePath(_CurveInPlane):
    """A 3-D curve through the start point: a figure eight that also rises and falls.

    l_d(t) = c + a (sin(ωt) u + ½ sin(2ωt) v + ½ (1 − cos(ωt)) w),  w = u × v,  a = 0.5 m × scale.

    Args:
        offset: c, shape (3,), metres.
        scale: a / 0.5 m.
        period: 2π/ω in seconds.
        basis: Orthonormal rows u, v (2 × 3); w completes a right-handed frame.
    """

    scale: float = 1.0
    period: float = 16.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.dim != 3:
            raise ConfigurationError(
                f"path 'curve3d' needs a spatial robot with 3 tracked axes, this one tracks {self.dim}"
            )
        self._normal = np.cross(self.basis[0], self.basis[1])

    def position(self, t: float) -> np.ndarray:
        phase = 2 * math.pi * t / self.period
        amplitude = 0.5 * self.scale
        return self.offset + amplitude * (
            math.sin(phase) * self.basis[0]
            + 0.5 * math.sin(2 * phase) * self.basis[1]
            + 0.5 * (1 - math.cos(phase)) * self._normal
        )


def spatial_plane(position: np.ndarray) -> np.ndarray:
    """The vertical plane facing the robot's base at ``position``, as a 2 × 3 basis.

    u is horizontal and perpendicular to the base-to-point direction, v is vertical (z): a path
    drawn in this plane sweeps sideways and up and down in front of the arm, within its reach.
    """
    radial = np.array([position[0], position[1], 0.0])
    if np.linalg.norm(radial) < 1e-9:
        radial = np.array([1.0, 0.0, 0.0])
    radial /= np.linalg.norm(radial)
    up = np.array([0.0, 0.0, 1.0])
    return np.vstack([np.cross(up, radial), up])


class TargetPath:
    """A target the user moves (the lab's gizmo) from ``start`` (m,), metres: l_d(t) is its latest position.

    Thread-safe: a GUI thread calls :meth:`set_target`, the engine thread calls :meth:`position`.
    Its derivative is estimated online like any other path's, so a jump shows up as a short
    velocity spike the controller rides out.
    """

    period = None  # no period: no cycle metrics

    def __init__(self, start: np.ndarray):
        self._target = np.array(start, dtype=float)
        self.dim = self._target.shape[0]
        self._lock = threading.Lock()

    def set_target(self, target: np.ndarray) -> None:
        """Move the target (metres); the shape must match the task space."""
        target = np.asarray(target, dtype=float)
        if target.shape != (self.dim,) or not np.all(np.isfinite(target)):
            raise ConfigurationError(f"target must be {self.dim} finite numbers, got {target!r}")
        with self._lock:
            self._target = target.copy()

    def position(self, t: float) -> np.ndarray:
        with self._lock:
            return self._target.copy()


# Backward differences of increasing order: l̇(t_k) ≈ Σ_i c_i l(t_{k−i}) / ι.
# The third-order one is the paper's; the lower ones serve while history is still short.
_BACKWARD_DIFFERENCES: tuple[tuple[float, ...], ...] = (
    (1.0, -1.0),
    (1.5, -2.0, 0.5),
    (11 / 6, -3.0, 1.5, -1 / 3),
)


class BackwardDifference:
    """Online estimate of l̇_d(t_k) from l_d(t_k), l_d(t_{k−1}), … (the paper's formula).

    l̇_d(t_k) = (11/6 l_d(t_k) − 3 l_d(t_{k−1}) + 3/2 l_d(t_{k−2}) − 1/3 l_d(t_{k−3})) / ι.

    Start-up: with one sample the estimate is 0 (the path is taken to start at rest), with two
    or three samples the first- and second-order backward differences are used. ``dt`` is ι in s.
    """

    def __init__(self, dt: float):
        if not dt > 0:
            raise ConfigurationError(f"sampling gap must be positive, got {dt}")
        self.dt = float(dt)
        self._samples: list[np.ndarray] = []

    def reset(self) -> None:
        """Forget the history (the next estimate is 0 again)."""
        self._samples.clear()

    def estimate(self, sample: np.ndarray) -> np.ndarray:
        """The estimate of l̇_d(t_k) were ``sample`` = l_d(t_k) pushed, without storing it."""
        samples = [np.asarray(sample, dtype=float), *self._samples[:3]]
        if len(samples) == 1:
            return np.zeros_like(samples[0])
        weights = _BACKWARD_DIFFERENCES[len(samples) - 2]
        return sum(w * s for w, s in zip(weights, samples)) / self.dt

    def push(self, sample: np.ndarray) -> np.ndarray:
        """Store l_d(t_k) and return the estimate of l̇_d(t_k)."""
        rate = self.estimate(sample)
        self._samples.insert(0, np.array(sample, dtype=float))
        del self._samples[3:]
        return rate


PAPER_PATH_PERIOD = 48.0
"""Period of the paper's path in seconds (lcm of 16 s and 24 s)."""

PATH_CHOICES: tuple[str, ...] = ("paper", "circle", "curve3d", "target")


def make_path(name: str, offset: np.ndarray, *, scale: float = 1.0, basis: np.ndarray | None = None) -> Path:
    """The path ``name`` of :data:`PATH_CHOICES` starting at ``offset`` c (m,), metres (usually f(q(t₀))).

    "target" is a :class:`TargetPath`: the lab's gizmo moves it; headless it holds the start.
    ``scale`` sizes it relative to the paper's path (circle radius and curve3d amplitude 0.5 m ×
    scale); ``basis`` is the 2 × m plane of a spatial arm (:func:`spatial_plane`).

    Raises:
        ConfigurationError: Unknown name (the message lists the choices).
    """
    if name == "paper":
        return PaperPath(offset, scale=scale, basis=basis)
    if name == "circle":
        return CirclePath(offset, radius=0.5 * scale, basis=basis)
    if name == "curve3d":
        return SpatialCurvePath(offset, scale=scale, basis=basis)
    if name == "target":
        return TargetPath(offset)
    raise UnknownChoice("path", name, PATH_CHOICES)
