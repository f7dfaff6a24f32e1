"""
Savitzky-Golay smoothing of a position buffer, as a cached linear operator.

``scipy.signal.savgol_filter`` costs more per call than the whole Koopman fit
(docs/design/prediction.md, "Smoothing operator"). The filter is linear in the data, so we apply
it once to the identity matrix and cache
the resulting (L, L) matrix per (L, window, polyorder): smoothing is then one small matmul, and the
result is exactly the one of ``savgol_filter(..., mode='interp')``.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import NDArray
from scipy.signal import savgol_filter

# Entries of the caches keyed by a buffer length. A new track walks through every length up to
# the fit window (151 samples by default) and the warm-up's; with 64 entries each track evicted
# the lengths the next one needed, and rebuilding a smoothing operator costs about 0.5 ms.
LENGTH_CACHE_SIZE = 512


def effective_window(length: int, window: int, polyorder: int) -> int:
    """
    Return the odd window used on a buffer of ``length`` samples, or 0 for no smoothing.

    A window longer than the buffer is shrunk to the longest odd length that fits; a window that
    cannot exceed ``polyorder`` (or is <= 1) means no smoothing.
    """
    if window <= 1:
        return 0
    window = min(window, length if length % 2 == 1 else length - 1)
    if window % 2 == 0:
        window -= 1
    return window if window > polyorder else 0


@functools.lru_cache(maxsize=LENGTH_CACHE_SIZE)
def savgol_matrix(length: int, window: int, polyorder: int) -> NDArray[np.float64]:
    """
    (length, length) matrix S with S @ x == savgol_filter(x, window, polyorder, mode='interp').

    ``window`` must already be valid for ``length`` (see :func:`effective_window`).
    """
    matrix = savgol_filter(np.eye(length), window, polyorder, axis=0, mode='interp')
    matrix.setflags(write=False)
    return matrix


def smooth(positions: NDArray[np.float64], window: int, polyorder: int) -> NDArray[np.float64]:
    """
    Savitzky-Golay smoothed copy of ``positions`` (L, 3), column by column.

    Buffers too short for the filter are returned unchanged (a copy).
    """
    length = positions.shape[0]
    used = effective_window(length, window, polyorder)
    if used == 0:
        return positions.copy()
    return savgol_matrix(length, used, polyorder) @ positions


@functools.lru_cache(maxsize=LENGTH_CACHE_SIZE)
def _savgol_tail(length: int, window: int, polyorder: int, rows: int) -> NDArray[np.float64]:
    """Return the newest ``rows`` rows of :func:`savgol_matrix`, contiguous."""
    tail = np.ascontiguousarray(savgol_matrix(length, window, polyorder)[-rows:])
    tail.setflags(write=False)
    return tail


def smooth_tail(positions: NDArray[np.float64], window: int, polyorder: int, rows: int
                ) -> NDArray[np.float64]:
    """
    Return the newest ``rows`` rows of :func:`smooth` (``positions``), the others not computed.

    A rollout starts from the newest samples only: smoothing the whole window for them would
    cost several times as much.
    """
    length = positions.shape[0]
    rows = min(rows, length)
    used = effective_window(length, window, polyorder)
    if used == 0:
        return positions[length - rows:].copy()
    return _savgol_tail(length, used, polyorder, rows) @ positions
