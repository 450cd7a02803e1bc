"""Joint-limit bands q⁻(t) ≤ q ≤ q⁺(t) for layers 2 and 3 of the FLTVE.

A band answers its bounds and their time derivatives at t; the derivatives enter ν (q̇⁺, q̇⁻)
exactly as in the paper's equations (5) and (7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Protocol

import numpy as np

from fltve_lab.errors import ConfigurationError, UnknownChoice
from fltve_lab.model.kinematics import end_effector_positions

__all__ = ["JointLimits", "ConstantBand", "ShrinkingBand", "OscillatingBand", "LIMIT_CHOICES", "make_limits",
           "BandWorkspace", "band_workspace"]


class JointLimits(Protocol):
    """Time-variant joint bounds, radians."""

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q⁻(t), q⁺(t)), each shape (n,)."""
        ...

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(q̇⁻(t), q̇⁺(t)), each shape (n,), rad/s."""
        ...


@dataclass
class ConstantBand:
    """A constant band centre ± half_width, the paper's q(t₀) ± π/12.

    Constant means immutable: ``center`` (n,) and ``half_width`` (scalar or per joint, ≥ 0), in
    radians, are read-only copies (an in-place edit raises ValueError: the compiled step copies a
    band once, so an edit it could not see must not be possible). Assigning new values validates
    and freezes them.
    """

    center: np.ndarray
    half_width: float | np.ndarray

    def __post_init__(self) -> None:
        self._freeze(self.center, self.half_width)

    def __setattr__(self, name: str, value) -> None:
        if name == "center" and "half_width" in self.__dict__:
            self._freeze(value, self.half_width)
        elif name == "half_width" and "center" in self.__dict__:
            self._freeze(self.center, value)
        else:
            object.__setattr__(self, name, value)

    def _freeze(self, center, half_width) -> None:
        """Validate, copy and make read-only (centre, half width); the rates are zero."""
        center = np.array(center, dtype=float)
        half = np.broadcast_to(np.asarray(half_width, dtype=float), center.shape).copy()
        if not np.all(np.isfinite(half)) or np.any(half < 0):
            raise ConfigurationError(f"limit half-width must be finite and >= 0, got {half_width}")
        center.flags.writeable = False
        half.flags.writeable = False
        zero = np.zeros_like(center)
        zero.flags.writeable = False
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "half_width", half)
        object.__setattr__(self, "_zero", zero)

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.center - self.half_width, self.center + self.half_width

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self._zero, self._zero


@dataclass
class ShrinkingBand:
    """A band that narrows smoothly: half width w(t) = w₁ + (w₀ − w₁) exp(−t/τ).

    The rates q̇⁺ = ẇ = −(w₀ − w₁) exp(−t/τ)/τ and q̇⁻ = −ẇ enter ν, so the ZND layers
    anticipate the moving bounds instead of lagging behind them.

    Args:
        center: Band centre per joint, shape (n,), radians.
        initial_half_width, final_half_width: w₀ ≥ w₁ > 0, radians.
        time_constant: τ in seconds (> 0).
    """

    center: np.ndarray
    initial_half_width: float
    final_half_width: float
    time_constant: float = 10.0

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=float)
        if not (0 < self.final_half_width <= self.initial_half_width and np.isfinite(self.initial_half_width)):
            raise ConfigurationError(
                "a shrinking band needs 0 < final half-width <= initial half-width, got "
                f"{self.final_half_width} and {self.initial_half_width}"
            )
        if not (np.isfinite(self.time_constant) and self.time_constant > 0):
            raise ConfigurationError(f"time constant τ must be positive seconds, got {self.time_constant}")

    def half_width(self, t: float) -> float:
        """w(t) in radians."""
        decay = np.exp(-t / self.time_constant)
        return self.final_half_width + (self.initial_half_width - self.final_half_width) * decay

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        w = self.half_width(t)
        return self.center - w, self.center + w

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        rate = -(self.initial_half_width - self.final_half_width) * np.exp(-t / self.time_constant) / self.time_constant
        ones = np.ones_like(self.center)
        return -rate * ones, rate * ones


@dataclass
class OscillatingBand:
    """A band of fixed width whose centre swings: c(t) = c + a sin(2πt/P) (all joints together).

    Args:
        center: c per joint, shape (n,), radians.
        half_width: w, radians (> a ≥ 0, so that q(t₀) = c starts inside).
        amplitude: a, radians.
        period: P in seconds.
    """

    center: np.ndarray
    half_width: float
    amplitude: float
    period: float = 20.0

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=float)
        if not (0 <= self.amplitude < self.half_width):
            raise ConfigurationError(
                f"an oscillating band needs 0 <= amplitude < half-width, got {self.amplitude} and {self.half_width}"
            )
        if not (np.isfinite(self.period) and self.period > 0):
            raise ConfigurationError(f"period must be positive seconds, got {self.period}")

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        middle = self.center + self.amplitude * np.sin(2 * np.pi * t / self.period)
        return middle - self.half_width, middle + self.half_width

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        rate = self.amplitude * 2 * np.pi / self.period * np.cos(2 * np.pi * t / self.period)
        rates = np.full_like(self.center, rate)
        return rates, rates


LIMIT_CHOICES: tuple[str, ...] = ("constant", "shrinking", "oscillating")


def make_limits(name: str, center: np.ndarray, half_width: float) -> JointLimits:
    """The band ``name`` around ``center`` (q(t₀)) with initial half width w = ``half_width`` (radians).

    "constant" is the paper's q(t₀) ± w; "shrinking" goes to ±w/2 (τ = 10 s), "oscillating" swings
    by w/3 (P = 20 s).

    Raises:
        ConfigurationError: Unknown name (lists the choices) or a width the band cannot take.
    """
    if name == "constant":
        return ConstantBand(center, half_width)
    if name == "shrinking":
        return ShrinkingBand(center, half_width, half_width / 2, time_constant=10.0)
    if name == "oscillating":
        return OscillatingBand(center, half_width, half_width / 3, period=20.0)
    raise UnknownChoice("limits", name, LIMIT_CHOICES)


class BandWorkspace(NamedTuple):
    """The ``points`` f(q) (K, m), metres, of the sampled ``joints`` q (K, n), q⁻ ≤ q ≤ q⁺ and A q = A q_a.

    ``spacing`` (m, :meth:`reachable`'s unit) is how finely the sample covers the region: the 95th
    percentile of the distances from each distinct point to its nearest other one.
    """

    points: np.ndarray
    joints: np.ndarray
    spacing: float

    def distance(self, point: np.ndarray) -> float:
        """Distance (m) from ``point`` (m tracked coordinates) to the nearest sampled point."""
        point = np.asarray(point, dtype=float).reshape(-1)
        if point.shape != (self.points.shape[1],) or not np.all(np.isfinite(point)):
            raise ConfigurationError(f"point must be {self.points.shape[1]} finite numbers (m), got {point!r}")
        return float(np.sqrt(np.min(np.sum((self.points - point) ** 2, axis=1))))

    def reachable(self, point: np.ndarray, slack: float = 2.0) -> bool:
        """Whether ``point`` lies within ``slack`` × :attr:`spacing` of the sampled region."""
        return self.distance(point) <= slack * self.spacing


def band_workspace(
    kinematics,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    task_rows: np.ndarray | None = None,
    anchor: np.ndarray | None = None,
    samples: int = 4000,
    seed: int = 0,
) -> BandWorkspace:
    """Sample the end-effector region reachable inside the band q⁻ ≤ q ≤ q⁺ (layers 2–3).

    Joints are drawn in the band, half of their coordinates uniformly and half on a bound (so
    the region's edges, reached with joints at their limits, are sampled as densely as its
    inside), and mapped through the kinematics' own f(q). With ``task_rows`` A (a layer-4 task
    A q̇ = 0 with B = 0, d = 0, which holds A q at its value A q_a) each draw is projected onto
    {q : A q = A q_a} (q ← q − A⁺ (A q − A q_a)) and kept only if still inside the band: what
    FLTVE can reach while meeting layers 2–4 (the posture task fixes the last link's angle).

    Args:
        kinematics: Has ``position(q)`` (or a vectorised ``positions(qs)``), f in metres.
        lower, upper: q⁻ ≤ q⁺, shape (n,), radians.
        task_rows: A, shape (j, n), or None (no layer 4).
        anchor: q_a, shape (n,), inside the band (needed with ``task_rows``).
        samples: Draws (before the task's rejections), ≥ 1.
        seed: Seed of the draws (the region is the same for the same arguments).

    Raises:
        ConfigurationError: Shapes that do not match, q⁻ > q⁺, no anchor for a task, or no
            draw satisfying the task inside the band.
    """
    lower = np.asarray(lower, dtype=float).reshape(-1)
    upper = np.asarray(upper, dtype=float).reshape(-1)
    n = lower.size
    if upper.shape != (n,) or not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ConfigurationError(f"q⁻ and q⁺ must be finite and of one length, got {lower.shape} and {upper.shape}")
    if np.any(lower > upper):
        raise ConfigurationError("q⁻ must not exceed q⁺ in any joint")
    if int(samples) < 1:
        raise ConfigurationError(f"samples must be at least 1, got {samples}")
    rng = np.random.default_rng(seed)
    fraction = rng.uniform(size=(int(samples), n))
    on_bound = rng.uniform(size=fraction.shape) < 0.5
    qs = np.where(on_bound, np.where(fraction < 0.5, lower, upper), lower + fraction * (upper - lower))
    if task_rows is not None:
        rows = np.atleast_2d(np.asarray(task_rows, dtype=float))
        if rows.shape[1:] != (n,):
            raise ConfigurationError(f"task rows A must have {n} columns, got shape {rows.shape}")
        if anchor is None:
            raise ConfigurationError("a task needs the anchor q_a whose A q_a it holds")
        anchor = np.asarray(anchor, dtype=float).reshape(-1)
        if anchor.shape != (n,):
            raise ConfigurationError(f"anchor q_a must have {n} entries, got {anchor.shape}")
        qs = qs - (qs @ rows.T - anchor @ rows.T) @ np.linalg.pinv(rows).T
        tolerance = 1e-12 * max(1.0, float(np.max(np.abs(upper - lower))))
        qs = qs[np.all((qs >= lower - tolerance) & (qs <= upper + tolerance), axis=1)]
        qs = np.clip(qs, lower, upper)
        if qs.shape[0] == 0:
            raise ConfigurationError("no joints inside the band satisfy the task: the band is too narrow for it")
    points = np.asarray(end_effector_positions(kinematics, qs), dtype=float)
    return BandWorkspace(points, qs, _spacing(points))


def _spacing(points: np.ndarray) -> float:
    """:attr:`BandWorkspace.spacing` (0 for one point): the 95th percentile measures the region's sparse
    inside, not its dense edges."""
    distinct = np.unique(np.round(points, 12), axis=0)
    if distinct.shape[0] < 2:
        return 0.0
    from scipy.spatial import cKDTree  # only here: the rest of the module needs no scipy

    distances, _ = cKDTree(distinct).query(distinct, k=2)
    return float(np.percentile(distances[:, 1], 95))
