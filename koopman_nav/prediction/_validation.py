"""Input checks shared by the predictors: clear ValueErrors at the edge, pure arrays inside."""

from __future__ import annotations

from koopman_nav.validation import integer
import numpy as np
from numpy.typing import ArrayLike, NDArray


def as_history(history: ArrayLike, name: str = 'history') -> NDArray[np.float64]:
    """
    Return ``history`` as a float (N, 3) array, or raise ValueError saying what is wrong.

    Args:
    ----
    history: (N, 3) obstacle positions [m], oldest first; N >= 1.
    name: what the error messages call it.

    """
    try:
        array = np.asarray(history, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name}: expected an (N, 3) array of numbers, '
                         f'got {type(history).__name__} ({error})') from None
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f'{name}: expected shape (N, 3), got {array.shape}')
    if array.shape[0] < 1:
        raise ValueError(f'{name}: expected at least 1 sample, got 0')
    if not np.all(np.isfinite(array)):
        bad_rows = np.flatnonzero(~np.all(np.isfinite(array), axis=1))
        raise ValueError(f'{name}: expected finite values, got NaN or inf in rows '
                         f'{bad_rows[:5].tolist()}{"..." if bad_rows.size > 5 else ""}')
    return array


def as_position(position: ArrayLike, name: str = 'position') -> NDArray[np.float64]:
    """Return ``position`` as a finite float (3,) array, or raise ValueError."""
    try:
        array = np.asarray(position, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name}: expected 3 numbers, got {type(position).__name__} ({error})'
                         ) from None
    if array.shape != (3,):
        raise ValueError(f'{name}: expected shape (3,), got {array.shape}')
    if not np.isfinite(array).all():
        raise ValueError(f'{name}: expected finite values, got {array.tolist()}')
    return array


def check_steps(steps: object) -> int:
    """Return ``steps`` as an int >= 1, or raise ValueError."""
    if type(steps) is int and steps >= 1:  # the per-period call: skip the general check
        return steps
    return integer(steps, 'steps', 1)
