"""Layer 4 of the FLTVE: a user linear task A(t) q̇ + B(t) q = d(t).

The paper's example for a planar arm is the posture of the last link, A = [1 … 1], B = 0,
d = 0: the joint sum, which is the last link's absolute angle, stays constant.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from fltve_lab.errors import ConfigurationError, UnknownChoice

__all__ = [
    "LinearTask",
    "PostureTask",
    "LockJointTask",
    "CoupleJointsTask",
    "CustomTask",
    "TASK_CHOICES",
    "make_task",
    "task_preset",
]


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


def _check_joint(index: int, n: int) -> None:
    if not 0 <= index < n:
        raise ConfigurationError(f"joint index {index + 1} out of range; this robot has joints 1..{n}")


@dataclass(frozen=True)
class LockJointTask:
    """Hold joint k = ``joint`` (zero-based) still: A = e_kᵀ, B = 0, d = 0, so q_k keeps its initial value."""

    joint: int

    def matrices(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _check_joint(self.joint, n)
        a = np.zeros((1, n))
        a[0, self.joint] = 1.0
        return a, np.zeros((1, n)), np.zeros(1)


@dataclass(frozen=True)
class CoupleJointsTask:
    """Move joints i = ``first`` and j = ``second`` ≠ i (zero-based) together: q̇_i − r q̇_j = 0, r = ``ratio``.

    A = e_iᵀ − r e_jᵀ, B = 0, d = 0.
    """

    first: int
    second: int
    ratio: float = 1.0

    def matrices(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        _check_joint(self.first, n)
        _check_joint(self.second, n)
        if self.first == self.second:
            raise ConfigurationError("coupling needs two different joints")
        a = np.zeros((1, n))
        a[0, self.first] = 1.0
        a[0, self.second] = -self.ratio
        return a, np.zeros((1, n)), np.zeros(1)


MatrixOrFunction = np.ndarray | Callable[[float], np.ndarray]


class CustomTask:
    """Any layer-4 task from Python: constant arrays or functions of t.

    Example, keeping q₁ + 2 q₃ at a value that drifts at 0.01 rad/s::

        task = CustomTask(A=[[1, 0, 2, 0, 0, 0]], B=np.zeros((1, 6)), d=lambda t: [0.01])
        FltveController(arm, q0, dt=0.01, gain=0.1, limits=band, task=task)

    Args:
        A: A(t), shape (j, n), or a function t → A(t).
        B: B(t), shape (j, n), or a function; None means 0.
        d: d(t), shape (j,), or a function; None means 0.
    """

    def __init__(self, A: MatrixOrFunction, B: MatrixOrFunction | None = None, d: MatrixOrFunction | None = None):
        self._a, self._b, self._d = A, B, d

    @staticmethod
    def _at(value, t: float):
        return np.asarray(value(t) if callable(value) else value, dtype=float)

    def matrices(self, t: float, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = np.atleast_2d(self._at(self._a, t))
        j = a.shape[0]
        b = np.zeros((j, n)) if self._b is None else np.atleast_2d(self._at(self._b, t))
        d = np.zeros(j) if self._d is None else np.atleast_1d(self._at(self._d, t))
        if a.shape != (j, n) or b.shape != (j, n) or d.shape != (j,):
            raise ConfigurationError(
                f"custom task shapes must be A ({j}, {n}), B ({j}, {n}), d ({j},); got {a.shape}, {b.shape}, {d.shape}"
            )
        return a, b, d


TASK_CHOICES: tuple[str, ...] = ("posture", "lock:K", "couple:I,J", "none")


def task_preset(task: str | None, posture: bool) -> str:
    """The layer-4 preset a setting means: ``task`` if given, else "posture" or "none" by ``posture``."""
    if task is not None:
        return task
    return "posture" if posture else "none"


def make_task(spec: str) -> LinearTask | None:
    """Parse a task preset of :data:`TASK_CHOICES`: "posture", "lock:K", "couple:I,J" (1-based joints), "none".

    Raises:
        ConfigurationError: The spec is none of them.
    """
    name, _, argument = spec.partition(":")
    try:
        if name == "posture" and not argument:
            return PostureTask()
        if name == "none" and not argument:
            return None
        if name == "lock" and argument:
            joint = int(argument)
            if joint < 1:
                raise ConfigurationError(f"task {spec!r}: joints are numbered from 1; use lock:K with K >= 1")
            return LockJointTask(joint - 1)
        if name == "couple" and argument:
            first, second = (int(v) for v in argument.split(","))
            if min(first, second) < 1:
                raise ConfigurationError(f"task {spec!r}: joints are numbered from 1; use couple:I,J with I, J >= 1")
            if first == second:
                raise ConfigurationError(
                    f"task {spec!r}: couple:I,J holds q_I - q_J, which is 0 when I = J = {first}; "
                    f"choose two different joints, e.g. couple:{first},{first + 1}"
                )
            return CoupleJointsTask(first - 1, second - 1)
    except ValueError as error:
        if isinstance(error, ConfigurationError):
            raise
    raise UnknownChoice("task", spec, TASK_CHOICES)
