"""Joint-limit bands q⁻(t) ≤ q ≤ q⁺(t) for layers 2 and 3 of the FLTVE.

A band answers its bounds and their time derivatives at t; the derivatives enter ν (q̇⁺, q̇⁻)
exactly as in the paper's equations (5) and (7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fltve_lab.errors import ConfigurationError

__all__ = ["JointLimits", "ConstantBand"]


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

    Args:
        center: Band centre per joint, shape (n,), radians.
        half_width: Half width (scalar or per joint), radians, >= 0.
    """

    center: np.ndarray
    half_width: float | np.ndarray

    def __post_init__(self) -> None:
        self.center = np.asarray(self.center, dtype=float)
        half = np.broadcast_to(np.asarray(self.half_width, dtype=float), self.center.shape)
        if not np.all(np.isfinite(half)) or np.any(half < 0):
            raise ConfigurationError(f"limit half-width must be finite and >= 0, got {self.half_width}")
        self.half_width = half.copy()
        self._zero = np.zeros_like(self.center)

    def bounds(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.center - self.half_width, self.center + self.half_width

    def rates(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self._zero, self._zero
