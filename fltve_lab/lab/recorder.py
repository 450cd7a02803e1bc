"""The lab's recording: samples of every controller in bounded ring buffers.

Each ring (:class:`RingBuffer`) is allocated once, so memory stays flat for hours. One shared
ring holds t, l_d(t), the desired point in the scene and the band q⁻(t), q⁺(t); one ring per
controller holds q, its slacks γ, θ (FLTVE's z = [q; γ; θ]), f(q), the end effector in the
scene, ‖f(q) − l_d‖ and the task quantity w·q. The plots read a decimated view
(:meth:`Recorder.history`), a download the whole window at full resolution.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fltve_lab.errors import ConfigurationError
from fltve_lab.lab.snapshot import ArmHistory, History
from fltve_lab.model.kinematics import PlanarArm

__all__ = ["Recorder", "RingBuffer", "RECORD_PERIOD_S", "WINDOW_S", "DISPLAY_POINTS", "end_effectors"]

RECORD_PERIOD_S = 0.01
"""Recorded samples are max(ι, this) simulated seconds apart (plots, traces, download)."""

WINDOW_S = 60.0
"""Simulated seconds of history kept in the ring buffers."""

DISPLAY_POINTS = 600
"""At most this many points per series go to the page (decimated from the rings)."""


class RingBuffer:
    """A FIFO of the newest ``capacity`` rows of ``width`` floats (both > 0) in one preallocated
    array: appending past the capacity overwrites the oldest row; nothing is ever reallocated."""

    def __init__(self, capacity: int, width: int):
        if capacity <= 0 or width <= 0:
            raise ConfigurationError(f"ring buffer needs capacity > 0 and width > 0, got {capacity} x {width}")
        self._data = np.full((int(capacity), int(width)), np.nan)
        self._total = 0

    @property
    def capacity(self) -> int:
        """Maximum number of rows kept."""
        return self._data.shape[0]

    @property
    def width(self) -> int:
        """Floats per row."""
        return self._data.shape[1]

    @property
    def storage(self) -> np.ndarray:
        """The preallocated rows (capacity × width), oldest overwritten first; for inspection."""
        return self._data

    @property
    def total(self) -> int:
        """Rows appended since the last :meth:`clear` (including overwritten ones)."""
        return self._total

    def __len__(self) -> int:
        return min(self._total, self.capacity)

    def clear(self) -> None:
        """Forget every row (the memory is kept)."""
        self._total = 0

    def append(self, row: np.ndarray) -> None:
        """Store one row (shape ``(width,)``), overwriting the oldest when full."""
        self._data[self._total % self.capacity] = row
        self._total += 1

    def indices(self, stride: int = 1) -> np.ndarray:
        """Global indices (0 = first row since clear) of the kept rows, oldest first.

        With ``stride`` > 1 only rows whose global index is a multiple of ``stride`` are
        returned, plus always the newest row. Aligning to the global index (not to the oldest
        kept row) keeps decimated plots from shimmering as the window slides.
        """
        first = self._total - len(self)
        if stride <= 1:
            return np.arange(first, self._total)
        start = -(-first // stride) * stride
        picked = np.arange(start, self._total, stride)
        if self._total and (picked.size == 0 or picked[-1] != self._total - 1):
            picked = np.append(picked, self._total - 1)
        return picked

    def assign(self, indices: np.ndarray, column: int, values: np.ndarray) -> None:
        """Overwrite columns ``column …`` of the kept rows with the given global indices
        (from :meth:`indices`) by ``values`` (one row of values per index)."""
        values = np.asarray(values, dtype=float)
        self._data[np.asarray(indices, dtype=np.int64) % self.capacity, column : column + values.shape[1]] = values

    def rows(self, indices: np.ndarray) -> np.ndarray:
        """Copies of the rows with the given global indices (from :meth:`indices`)."""
        return self._data[np.asarray(indices, dtype=np.int64) % self.capacity].copy()

    def view(self, stride: int = 1) -> np.ndarray:
        """The kept rows oldest first (every ``stride``-th, see :meth:`indices`), a copy."""
        return self.rows(self.indices(stride))


def end_effectors(kinematics, qs: np.ndarray) -> np.ndarray:
    """The end effector (the last link point, metres, 3-D) of each configuration in ``qs``
    (K × n): one batched f(q) for a planar arm (its points lie at z = 0), else one
    ``link_points`` per row."""
    ee = np.zeros((qs.shape[0], 3))
    if isinstance(kinematics, PlanarArm):
        ee[:, :2] = kinematics.positions(qs)
    else:
        for k, q in enumerate(qs):
            ee[k] = kinematics.link_points(q)[-1]
    return ee


class Recorder:
    """Ring buffers of the last :data:`WINDOW_S` simulated seconds of one run.

    Args:
        kinematics: The robot's kinematics (``task_dim`` m, ``link_points``; a
            :class:`~fltve_lab.model.kinematics.PlanarArm`'s batched ``positions``).
        axes: The tracked scene axes of f(q) (m of x, y, z).
        scene_base: The scene point whose untracked axes the desired point keeps (metres).
        n, arms, dt: Joints, controllers recorded, sampling gap ι (s).

    Attributes:
        every: A sample is recorded every this many steps.
        shared: The ring of t, l_d, the desired scene point and the band.
        arm_rings: One ring per controller.
    """

    def __init__(self, kinematics, n: int, axes, scene_base: np.ndarray, arms: int, dt: float):
        self.every = max(1, round(RECORD_PERIOD_S / dt))
        capacity = int(math.ceil(WINDOW_S / (self.every * dt)))
        m = kinematics.task_dim
        self._kinematics, self._n, self._m = kinematics, n, m
        self._axes = np.asarray(axes, dtype=np.int64)
        self.shared = RingBuffer(capacity, 1 + m + 3 + 2 * n)
        self.arm_rings = [RingBuffer(capacity, 3 * n + m + 5) for _ in range(arms)]
        self._shared_row = np.empty(self.shared.width)
        self._shared_row[1 + m : 4 + m] = scene_base  # the untracked axes of the desired point never change
        self._desired_columns = 1 + m + self._axes
        self._arm_row = np.full(self.arm_rings[0].width, np.nan)
        self._derived = 0  # samples (global index) whose f(q), end effector and error are filled in

    def record(self, t: float, target: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               states: Sequence[np.ndarray], weights: np.ndarray) -> None:
        """Append one sample of every controller at t (the state before the step from t).

        This runs every recorded step of every session, so it only copies: rows are filled in
        place, and the kinematic columns (f(q), the end effector, ‖f(q) − l_d‖) are computed
        for all new samples at once when something reads the rings (:meth:`_derive`: one
        batched f(q) for a planar arm instead of one kinematics call per arm and sample).

        Args:
            t, target, lower, upper: Simulated time (s), l_d(t) on the tracked axes, the band
                q⁻(t), q⁺(t) (rad).
            states: Each controller's state (q, or FLTVE's z = [q; γ; θ]), in ring order.
            weights: w of the task quantity w·q (in force now: kept per sample).
        """
        n, m = self._n, self._m
        row = self._shared_row
        row[0] = t
        row[1 : 1 + m] = target
        row[self._desired_columns] = target
        row[4 + m : 4 + m + n] = lower
        row[4 + m + n :] = upper
        self.shared.append(row)
        row = self._arm_row
        for state, ring in zip(states, self.arm_rings):
            q = state[:n]
            row[:n] = q
            row[n : 3 * n] = state[n:] if state.size == 3 * n else np.nan
            row[-1] = float(weights @ q)
            ring.append(row)

    def _derive(self) -> None:
        """Fill f(q), the end effector and the error of the samples recorded since the last
        call (those still in the window), all at once."""
        total = self.shared.total
        start = max(self._derived, total - self.shared.capacity)
        self._derived = total
        if start >= total:
            return
        n, m = self._n, self._m
        picked = np.arange(start, total)
        targets = self.shared.rows(picked)[:, 1 : 1 + m]
        for ring in self.arm_rings:
            ee = end_effectors(self._kinematics, ring.rows(picked)[:, :n])
            position = ee[:, self._axes]
            derived = np.empty((picked.size, m + 4))
            derived[:, :m] = position
            derived[:, m : m + 3] = ee
            derived[:, -1] = np.sqrt(np.sum((position - targets) ** 2, axis=1))
            ring.assign(picked, 3 * n, derived)

    def history(self) -> History:
        """At most :data:`DISPLAY_POINTS` evenly spaced samples of the window, for the plots."""
        self._derive()
        n, m = self._n, self._m
        stride = max(1, math.ceil(len(self.shared) / DISPLAY_POINTS))
        picked = self.shared.indices(stride)
        shared = self.shared.rows(picked)
        arms = []
        for ring in self.arm_rings:
            rows = ring.rows(picked)
            arms.append(ArmHistory(q=rows[:, :n], ee=rows[:, 3 * n + m : 3 * n + m + 3], error=rows[:, -2],
                                   task_value=rows[:, -1]))
        bands = 1 + m + 3
        return History(time=shared[:, 0], desired=shared[:, 1 + m : bands], lower=shared[:, bands : bands + n],
                       upper=shared[:, bands + n :], arms=tuple(arms))

    def shared_columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The whole window: t, l_d(t), q⁻(t), q⁺(t) (one row per sample)."""
        n, m = self._n, self._m
        shared = self.shared.view()
        bands = 1 + m + 3
        return shared[:, 0], shared[:, 1 : 1 + m], shared[:, bands : bands + n], shared[:, bands + n :]

    def arm_columns(self, index: int, fltve: bool) -> dict[str, np.ndarray | None]:
        """The whole window of controller ``index``: q, γ, θ (FLTVE only), f(q), the error."""
        self._derive()
        n, m = self._n, self._m
        rows = self.arm_rings[index].view()
        return {
            "q": rows[:, :n],
            "slack_upper": rows[:, n : 2 * n] if fltve else None,
            "slack_lower": rows[:, 2 * n : 3 * n] if fltve else None,
            "actual": rows[:, 3 * n : 3 * n + m],
            "error": rows[:, -2],
        }
