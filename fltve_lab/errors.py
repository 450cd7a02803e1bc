"""Package exceptions.

Every error a user can cause derives from :class:`FltveError`, so the CLI and the lab can catch
one type, show its message and carry on. Each message names the problem and the valid choices.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TypeVar

_Choice = TypeVar("_Choice")


class FltveError(Exception):
    """Base class of every fltve-lab error."""


class ConfigurationError(FltveError, ValueError):
    """A setting is out of range or of the wrong shape (bad user input)."""


class UnknownChoice(ConfigurationError):
    """A ``setting`` (e.g. "path") whose ``value`` is none of its valid ``choices``."""

    def __init__(self, setting: str, value: object, choices: Iterable[str]):
        self.setting = setting
        self.value = value
        self.choices = tuple(choices)
        super().__init__(f"unknown {setting} {value!r}; choose one of: {', '.join(self.choices)}")


def check_choice(setting: str, value: _Choice, choices: Iterable[str]) -> _Choice:
    """``value`` if it is one of ``choices``, else :class:`UnknownChoice` naming them all."""
    if value not in tuple(choices):
        raise UnknownChoice(setting, value, choices)
    return value


class RobotError(FltveError):
    """A robot could not be loaded: unknown name, unparsable or unsafe URDF."""


class FrameNotFound(RobotError):
    """The end-effector ``frame`` asked for is none of the model's ``frames``."""

    def __init__(self, frame: str, frames: list[str]):
        self.frame = frame
        self.frames = list(frames)
        super().__init__(f"frame {frame!r} not found; available frames: {', '.join(self.frames)}")


class DivergenceError(FltveError):
    """A controller step produced a non-finite or exploding state.

    Attributes:
        step: Index k of the step that failed, which started at ``time`` t_k in seconds.
        reason: Human-readable cause (e.g. "non-finite joint angles").
    """

    def __init__(self, step: int, time: float, reason: str):
        self.step = step
        self.time = time
        self.reason = reason
        super().__init__(f"diverged at step {step} (t = {time:.4g} s): {reason}")


class QpFailure(DivergenceError):
    """The QP of a QP-based IK step has no solution (infeasible constraints, singular problem).

    Attributes:
        problem: The step's ``qpsolvers.Problem`` (P, q, G, h, A, b), for investigation.
        solution: The backend's answer (a ``qpsolvers.Solution``: found, x, extras).
    """

    def __init__(self, step: int, time: float, reason: str, problem: object, solution: object):
        self.problem = problem
        self.solution = solution
        super().__init__(step, time, reason)
