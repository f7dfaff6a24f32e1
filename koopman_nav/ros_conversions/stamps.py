"""Seconds <-> builtin_interfaces/Time, the stamps of every message."""

from __future__ import annotations

import math

from builtin_interfaces.msg import Time

NANOSECONDS_PER_SECOND = 1_000_000_000


def seconds_to_stamp(stamp_s: float) -> Time:
    """Return a builtin_interfaces/Time from seconds (>= 0, rounded to the nanosecond)."""
    if not math.isfinite(stamp_s) or stamp_s < 0:
        raise ValueError(f'stamp_s: expected a finite time >= 0, got {stamp_s!r}')
    total_ns = int(round(stamp_s * NANOSECONDS_PER_SECOND))
    return Time(sec=total_ns // NANOSECONDS_PER_SECOND,
                nanosec=total_ns % NANOSECONDS_PER_SECOND)


def stamp_to_seconds(stamp: Time) -> float:
    """Return the seconds of a builtin_interfaces/Time."""
    return stamp.sec + stamp.nanosec / NANOSECONDS_PER_SECOND
