"""
Checks of configuration values shared by the cores' config dataclasses (no rclpy).

Each returns the value in its canonical type or raises a ValueError that names the field and
says what was expected, so a bad parameter file fails at start-up with the reason.
"""

from __future__ import annotations

import math
import numbers


def integer(value: object, name: str, low: int, high: int | None = None) -> int:
    """``value`` as an int in low..high (``high`` None: no upper bound); bools are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f'{name}: expected an integer, got {value!r}')
    if value < low or (high is not None and value > high):
        expected = f'in {low}..{high}' if high is not None else f'>= {low}'
        raise ValueError(f'{name}: expected an integer {expected}, got {value}')
    return int(value)


def finite(value: object, name: str) -> float:
    """``value`` as a finite float; bools are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name}: expected a finite number, got {value}')
    return value


def positive(value: object, name: str) -> float:
    """``value`` as a finite float > 0; bools are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f'{name}: expected a positive number, got {value!r}')
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f'{name}: expected a positive finite number, got {value}')
    return value


def non_negative(value: object, name: str) -> float:
    """``value`` as a finite float >= 0; bools are refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f'{name}: expected a number >= 0, got {value!r}')
    value = float(value)
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f'{name}: expected a finite number >= 0, got {value}')
    return value
