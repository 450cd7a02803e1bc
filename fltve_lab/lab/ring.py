"""Bounded ring buffers: the lab's history, allocated once so memory stays flat for hours."""

from __future__ import annotations

import numpy as np

from fltve_lab.errors import ConfigurationError

__all__ = ["RingBuffer"]


class RingBuffer:
    """A fixed-capacity FIFO of float rows in one preallocated ``(capacity, width)`` array.

    Appending past the capacity overwrites the oldest row; nothing is ever reallocated.

    Args:
        capacity: Number of rows kept (the newest ones), > 0.
        width: Number of floats per row, > 0.
    """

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
