"""Joint-limit bands q⁻(t) ≤ q ≤ q⁺(t) for layers 2 and 3 of the FLTVE.

A band answers its bounds and their time derivatives at t; the derivatives enter ν (q̇⁺, q̇⁻)
exactly as in the paper's equations (5) and (7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fltve_lab.errors import ConfigurationError, UnknownChoice

__all__ = ["JointLimits", "ConstantBand", "ShrinkingBand", "OscillatingBand", "LIMIT_CHOICES", "make_limits"]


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

    Constant means immutable: ``center`` and ``half_width`` are read-only copies (an in-place
    edit raises ValueError; the compiled step copies a band once, so an edit it could not see
    must not be possible). Assign new values to change the band: they are validated and frozen.

    Args:
        center: Band centre per joint, shape (n,), radians.
        half_width: Half width (scalar or per joint), radians, >= 0.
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
        initial_half_width: w₀, radians (> 0).
        final_half_width: w₁, radians (0 < w₁ <= w₀).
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
        half_width: Half width w, radians (> a so that q(t₀) = c starts inside).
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

    def _shift(self, t: float) -> float:
        return self.amplitude * np.sin(2 * np.pi * t / self.period)

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        middle = self.center + self._shift(t)
        return middle - self.half_width, middle + self.half_width

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        rate = self.amplitude * 2 * np.pi / self.period * np.cos(2 * np.pi * t / self.period)
        rates = np.full_like(self.center, rate)
        return rates, rates


LIMIT_CHOICES: tuple[str, ...] = ("constant", "shrinking", "oscillating")


def make_limits(name: str, center: np.ndarray, half_width: float) -> JointLimits:
    """A named band around ``center`` (q(t₀)) with initial half width ``half_width`` (radians).

    * "constant": the paper's q(t₀) ± w.
    * "shrinking": from ±w to ±w/2 with τ = 10 s.
    * "oscillating": ±w around a centre swinging by w/3 with a 20 s period.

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
