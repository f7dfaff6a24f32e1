"""Parameters of the obstacle tracker: one frozen, validated dataclass (no rclpy)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
import math
import numbers

from koopman_nav.parameters import config_options


@dataclass(frozen=True)
class TrackerConfig:
    """Parameters of :class:`koopman_nav.tracking.Tracker`.

    Attributes
    ----------
    ts: sampling period [s] of the track histories (the paper: Ts = 0.2 s, the scan period).
    gate_m: largest distance [m] between a detection and a track's constant-velocity predicted
        position for the two to be associated.
    gate_growth_m_s: the gate widens by this much per second since the track was last seen [m/s].
    confirm_hits: consecutive hits that make a tentative track confirmed.
    delete_after_s: a confirmed track not seen for longer than this [s] is deleted (a tentative
        one is deleted at its first miss).
    history_length: samples kept per track (the paper's buffer H, oldest dropped); 151 samples
        (30 s) is what the default Koopman predictor reads (KoopmanConfig().window_samples).
    savgol_window: Savitzky-Golay window [samples] of the history; shorter buffers use the
        longest odd window that fits (koopman_nav.prediction.smoothing).
    savgol_polyorder: Savitzky-Golay polynomial order.
    velocity_window: samples of smoothed history over which the velocity is differenced.
    radius_window: the radius is the median of the last this many radii (robust to partial
        views and to one bad cluster).
    """

    ts: float = 0.2
    gate_m: float = 1.0
    gate_growth_m_s: float = 1.0
    confirm_hits: int = 3
    delete_after_s: float = 1.0
    history_length: int = 151
    savgol_window: int = 11
    savgol_polyorder: int = 2
    velocity_window: int = 3
    radius_window: int = 10

    def __post_init__(self) -> None:
        for name in ('ts', 'gate_m', 'delete_after_s'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
                    math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name}: expected a positive number, got {value!r}')
            object.__setattr__(self, name, float(value))
        growth = self.gate_growth_m_s
        if isinstance(growth, bool) or not isinstance(growth, numbers.Real) or not (
                math.isfinite(growth) and growth >= 0.0):
            raise ValueError(f'gate_growth_m_s: expected a number >= 0, got {growth!r}')
        object.__setattr__(self, 'gate_growth_m_s', float(growth))
        for name, low in (('confirm_hits', 1), ('history_length', 2), ('savgol_window', 0),
                          ('savgol_polyorder', 0), ('velocity_window', 1),
                          ('radius_window', 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
                raise ValueError(f'{name}: expected an integer >= {low}, got {value!r}')
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'tracking'
                        ) -> 'TrackerConfig':
        """Build a config from flat ROS-style parameters, e.g. {'tracking.gate_m': 1.0}."""
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'tracking option'))
