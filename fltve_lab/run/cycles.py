"""Repeatability on a periodic path: how far the joints move per period.

Minimum-norm redundancy resolution is not repeatable: a closed path in task space need not give
a closed path in joint space, so after each period P of l_d the joints may end elsewhere. With
t₀ = 0 and P the path's period, cycle k (k = 1, 2, …) spans [(k−1)P, kP] and

* its joint change is ‖q(kP) − q((k−1)P)‖_∞ (radians);
* its worst margin is max over the cycle and the joints of max(q − q⁺, q⁻ − q) (radians, > 0
  means a joint left its band).

A repeatable scheme's change per cycle falls to zero (the end-of-cycle posture settles to a fixed
point); the paper's minimum-norm step's does not (``reproduce``'s "long runs"). Samples are taken at
the nearest step, k_P = round(kP/ι).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

__all__ = ["CycleMetrics", "CycleTracker", "PerCycle", "cycle_end_step", "cycle_metrics", "path_period", "per_cycle"]


class CycleMetrics(NamedTuple):
    """The `run --json` keys of a periodic path: the completed ``cycles`` and the ``cycle_change``
    ‖q(t_c) − q(t_c − P)‖_∞ (rad) over the last one, ending at t_c; None without a period (the change
    also before the first period ends)."""

    cycles: int | None
    cycle_change: float | None


class PerCycle(NamedTuple):
    """Per completed cycle (index 0 is cycle 1): its joint change and worst margin, radians (module docstring)."""

    joint_change: np.ndarray
    worst_margin: np.ndarray


def path_period(path: object) -> float | None:
    """The period P of a path in seconds (its ``period`` attribute), or None (e.g. a dragged target)."""
    period = getattr(path, "period", None)
    if period is None:
        return None
    period = float(period)
    return period if math.isfinite(period) and period > 0 else None


def cycle_end_step(cycle: int, dt: float, period: float) -> int:
    """The step index round(kP/ι) at which cycle k ends (k = 0: t₀)."""
    return int(round(cycle * period / dt))


def _cycle_rows(rows: int, dt: float, period: float) -> np.ndarray:
    """Row indices round(kP/ι) of the cycle ends k = 0, 1, … that lie within ``rows`` samples."""
    count = int(math.floor((rows - 1) * dt / period + 1e-9))
    return np.array([cycle_end_step(k, dt, period) for k in range(count + 1)], dtype=int)


def cycle_metrics(q: np.ndarray, dt: float, period: float | None) -> CycleMetrics:
    """Completed cycles and the joint change over the last one of q(t_k), shape (K+1, n), at gap ι = ``dt``
    and period P (s; None for a path without one)."""
    if period is None:
        return CycleMetrics(None, None)
    ends = _cycle_rows(q.shape[0], dt, period)
    cycles = ends.size - 1
    if cycles < 1:
        return CycleMetrics(0, None)
    change = float(np.max(np.abs(q[ends[-1]] - q[ends[-2]])))
    return CycleMetrics(cycles, change)


def per_cycle(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, dt: float, period: float) -> PerCycle:
    """Joint change and worst margin of every completed cycle of q(t_k) in the band q⁻(t_k), q⁺(t_k)
    (each (K+1, n), radians), at gap ι = ``dt`` and period P (s)."""
    ends = _cycle_rows(q.shape[0], dt, period)
    margin = np.max(np.maximum(q - upper, lower - q), axis=1)
    change = np.array([np.max(np.abs(q[b] - q[a])) for a, b in zip(ends[:-1], ends[1:])])
    worst = np.array([np.max(margin[a : b + 1]) for a, b in zip(ends[:-1], ends[1:])])
    return PerCycle(change, worst)


class CycleTracker:
    """:func:`cycle_metrics` of a run observed one step at a time (the lab's live readout), from q(t₀) = ``q0``
    (rad) at gap ι = ``dt`` and period P (s; None for a path without one: then nothing is tracked)."""

    def __init__(self, dt: float, period: float | None, q0: np.ndarray):
        self._dt = dt
        self._period = period
        self._last = np.array(q0, dtype=float)
        self._cycles = 0
        self._change: float | None = None
        self._next = cycle_end_step(1, dt, period) if period is not None else -1

    @property
    def metrics(self) -> CycleMetrics:
        """Completed cycles and the joint change over the last one (None without a period)."""
        if self._period is None:
            return CycleMetrics(None, None)
        return CycleMetrics(self._cycles, self._change)

    def observe(self, step: int, q: np.ndarray) -> None:
        """q(t_step) after a step; at the end of a cycle its ∞-norm change is taken."""
        if step != self._next:
            return
        self._change = float(np.max(np.abs(q - self._last)))
        self._last = np.array(q, dtype=float)
        self._cycles += 1
        self._next = cycle_end_step(self._cycles + 1, self._dt, self._period)
