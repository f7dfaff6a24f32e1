"""
Checks of configuration values: the one home of the cores' config validation (no rclpy).

Each check returns the value in its canonical type or raises a ValueError that names the field
(or the key path of a scenario file, e.g. ``obstacles[2].motion.radius``) and says what was
expected, so a bad parameter file or scenario fails at start-up with the reason. Bools are
refused wherever a number is expected.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import math
import numbers
from typing import Any

AXES = 3


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def integer(value: Any, name: str, low: int | None = None, high: int | None = None) -> int:
    """Return ``value`` as an int in low..high (None: no bound on that side)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f'{name}: expected an integer, got {value!r}')
    number = int(value)
    if (low is not None and number < low) or (high is not None and number > high):
        if high is None:
            expected = f'>= {low}'
        elif low is None:
            expected = f'<= {high}'
        else:
            expected = f'in {low}..{high}'
        raise ValueError(f'{name}: expected an integer {expected}, got {value}')
    return number


def finite(value: Any, name: str) -> float:
    """Return ``value`` as a finite float."""
    if not _is_real(value):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name}: expected a finite number, got {value}')
    return value


def positive(value: Any, name: str) -> float:
    """Return ``value`` as a finite float > 0."""
    if not _is_real(value):
        raise ValueError(f'{name}: expected a positive number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name}: expected a positive finite number, got {value}')
    if value <= 0.0:
        raise ValueError(f'{name}: expected a positive number, got {value}')
    return value


def non_negative(value: Any, name: str) -> float:
    """Return ``value`` as a finite float >= 0."""
    if not _is_real(value):
        raise ValueError(f'{name}: expected a number >= 0, got {value!r}')
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f'{name}: expected a finite number >= 0, got {value}')
    return value


def bounded(value: Any, name: str, low: float, high: float) -> float:
    """Return ``value`` as a float in [low, high]."""
    if not _is_real(value) or not low <= value <= high:
        raise ValueError(f'{name}: expected a number in [{low:g}, {high:g}], got {value!r}')
    return float(value)


def non_negative_number(value: Any, name: str) -> float:
    """Return ``value`` as a finite float >= 0, in the scenario files' wording."""
    if not _is_real(value) or not math.isfinite(value) or value < 0:
        raise ValueError(f'{name}: expected a non-negative number, got {value!r}')
    return float(value)


def boolean(value: Any, name: str) -> bool:
    """Return ``value`` if it is a bool (1 and 'yes' are refused)."""
    if not isinstance(value, bool):
        raise ValueError(f'{name}: expected true or false, got {value!r}')
    return value


def one_of(value: Any, name: str, choices: Sequence[object]) -> Any:
    """Return ``value`` if it is one of ``choices``."""
    if value not in choices:
        raise ValueError(f'{name}: expected one of {tuple(choices)}, got {value!r}')
    return value


def axes(value: Any, name: str, check: Callable[[Any, str], float] = finite
         ) -> tuple[float, ...]:
    """Return (x, y, z) as floats, each passed through ``check``."""
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f'{name}: expected {AXES} numbers (x, y, z), got {value!r}') from None
    if len(items) != AXES:
        raise ValueError(f'{name}: expected {AXES} numbers (x, y, z), got {len(items)}')
    return tuple(check(item, name) for item in items)


def number_tuple(value: Any, name: str, check: Callable[[Any, str], float] = finite
                 ) -> tuple[float, ...]:
    """Return a sequence of any length as a tuple of floats, each passed through ``check``."""
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f'{name}: expected a sequence of numbers, got {value!r}') from None
    return tuple(check(item, name) for item in items)


def integer_tuple(value: Any, name: str) -> tuple[int, ...]:
    """Return a sequence of any length as a tuple of ints."""
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f'{name}: expected a sequence of integers, got {value!r}') from None
    return tuple(integer(item, name) for item in items)


# --- documents (scenario files): checks that name the key path ---------------------------

def key_error(path: str, message: str) -> ValueError:
    """Return the ValueError of the key ``path``: '``path``: ``message``'."""
    return ValueError(f'{path}: {message}')


def mapping(value: Any, path: str) -> Mapping[str, Any]:
    """Return ``value`` if it is a mapping."""
    if not isinstance(value, Mapping):
        raise key_error(path, f'expected a mapping, got {value!r}')
    return value


def check_keys(data: Mapping[str, Any], path: str, required: Sequence[str],
               optional: Sequence[str] = ()) -> None:
    """Raise ValueError naming the first unknown or missing key of ``data``."""
    prefix = f'{path}.' if path else ''
    for key in data:
        if key not in required and key not in optional:
            allowed = ', '.join(sorted([*required, *optional]))
            raise key_error(f'{prefix}{key}', f'unknown key (allowed: {allowed})')
    for key in required:
        if key not in data:
            raise key_error(f'{prefix}{key}', 'missing required key')


def vector(value: Any, path: str, size: int) -> tuple[float, ...]:
    """Return a list of ``size`` finite numbers as a tuple of floats."""
    if (isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence)
            or len(value) != size):
        raise key_error(path, f'expected a list of {size} numbers, got {value!r}')
    return tuple(finite(item, f'{path}[{index}]') for index, item in enumerate(value))


def sequence(value: Any, path: str) -> Sequence[Any]:
    """Return ``value`` if it is a list (not a string or a mapping)."""
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, Sequence):
        raise key_error(path, f'expected a list, got {value!r}')
    return value
