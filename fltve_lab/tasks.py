"""Layer 4 of the FLTVE: a user linear task A(t) q̇ + B(t) q = d(t).

The paper's example for a planar arm is the posture of the last link, A = [1 … 1], B = 0,
d = 0: the joint sum, which is the last link's absolute angle, stays constant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

__all__ = ["LinearTask", "PostureTask"]


class LinearTask(Protocol):
    """A(t) ∈ R^{j×n}, B(t) ∈ R^{j×n}, d(t) ∈ R^j."""

    def matrices(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A(t), B(t), d(t)) for an arm of n joints."""
        ...


@dataclass(frozen=True)
class PostureTask:
    """Keep the joint sum (the last link's angle of a planar arm) constant: A = 1ᵀ, B = 0, d = 0."""

    def matrices(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return np.ones((1, n)), np.zeros((1, n)), np.zeros(1)
