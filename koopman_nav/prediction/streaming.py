"""Helpers of the streaming predictor: its sample buffer and the speed limit of a combined path."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def _limit_steps(path: NDArray[np.float64], longest_m: float) -> NDArray[np.float64]:
    """
    Return ``path`` with every step shortened to at most ``longest_m``.

    Per-step weights can mix experts that disagree into a jump from one position to the
    next.
    """
    steps = path[1:] - path[:-1]
    if steps.size == 0 or np.einsum('ij,ij->i', steps, steps).max() <= longest_m ** 2:
        return path
    path = path.copy()
    for index in range(1, path.shape[0]):
        step = path[index] - path[index - 1]
        length = float(np.linalg.norm(step))
        if length > longest_m:
            path[index] = path[index - 1] + step * (longest_m / length)
    return path


class _SampleBuffer:
    """
    The newest ``capacity`` (t, x, y, z) rows, always readable as one contiguous array.

    Rows go into a block twice the capacity; when the block is full the newest capacity - 1
    rows move to its front, so appends are O(1) amortized and reads never copy.
    """

    def __init__(self, capacity: int) -> None:
        self._capacity = capacity
        self._block = np.empty((2 * capacity, 4))
        self._start = 0
        self._count = 0

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        self._start = self._count = 0

    def append(self, t: float, position: NDArray[np.float64]) -> None:
        end = self._start + self._count
        if end == self._block.shape[0]:
            keep = self._count - 1 if self._count == self._capacity else self._count
            self._block[:keep] = self._block[end - keep:end]
            self._start, self._count, end = 0, keep, keep
        elif self._count == self._capacity:
            self._start += 1
            self._count -= 1
        self._block[end, 0] = t
        self._block[end, 1:] = position
        self._count += 1

    @property
    def rows(self) -> NDArray[np.float64]:
        """(count, 4) view of the rows, oldest first."""
        return self._block[self._start:self._start + self._count]

    @property
    def last_time(self) -> float:
        return float(self._block[self._start + self._count - 1, 0])
