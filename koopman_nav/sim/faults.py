"""
Sensor and link faults of a scenario (its ``faults:`` section) and the benchmark's presets.

The faults make the simulated sensors and the command link imperfect in the ways a real UAV's
are, so a benchmark can measure how the pipeline degrades:

- ``lidar_drop_probability``: each LiDAR revolution is lost with this probability;
- ``scan_latency_s``: a revolution is delivered this long after it was captured (stamped with
  its capture time, as a driver does);
- ``point_dropout_fraction``: each return of a delivered scan is lost with this probability;
- ``odometry_noise_std_m`` / ``odometry_velocity_noise_std_m_s``: Gaussian noise on the
  reported position [m] and velocity [m/s], per axis;
- ``odometry_latency_s``: the reported state is the one this long ago;
- ``command_latency_s``: added to the UAV model's own command latency.

Every random draw comes from the World's seeded fault streams, so a scenario, its faults and a
seed fix the run. :class:`koopman_nav.sim.World` applies them (``poll_scans``, ``odometry``);
the simulator node calls the same methods.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

from koopman_nav.validation import bounded, check_keys, mapping

# Upper bounds of the validation: beyond them a fault is not a fault but a broken sensor.
MAX_LATENCY_S = 5.0  # [s] scan, odometry and command latencies
MAX_ODOMETRY_NOISE_M = 10.0  # [m] position noise std
MAX_ODOMETRY_VELOCITY_NOISE_M_S = 10.0  # [m/s] velocity noise std


@dataclass(frozen=True)
class FaultSpec:
    """
    The faults of a scenario (all zero: perfect sensors and link).

    See the module docstring for the meaning of each field.
    """

    lidar_drop_probability: float = 0.0
    scan_latency_s: float = 0.0
    point_dropout_fraction: float = 0.0
    odometry_noise_std_m: float = 0.0
    odometry_velocity_noise_std_m_s: float = 0.0
    odometry_latency_s: float = 0.0
    command_latency_s: float = 0.0

    def __post_init__(self) -> None:
        """Validate every field; ValueError names it (``faults.<name>``)."""
        bounds = {'lidar_drop_probability': 1.0, 'point_dropout_fraction': 1.0,
                  'scan_latency_s': MAX_LATENCY_S, 'odometry_latency_s': MAX_LATENCY_S,
                  'command_latency_s': MAX_LATENCY_S,
                  'odometry_noise_std_m': MAX_ODOMETRY_NOISE_M,
                  'odometry_velocity_noise_std_m_s': MAX_ODOMETRY_VELOCITY_NOISE_M_S}
        for name, high in bounds.items():
            object.__setattr__(self, name, bounded(getattr(self, name), f'faults.{name}', 0.0,
                                                   high))
        if self.lidar_drop_probability >= 1.0:
            raise ValueError('faults.lidar_drop_probability: expected < 1 (1 drops every '
                             'scan: no LiDAR at all)')

    @property
    def any(self) -> bool:  # noqa: A003 (reads like numpy's .any(); callers use it)
        """Whether any fault is set."""
        return any(getattr(self, f.name) for f in fields(self))

    @classmethod
    def from_dict(cls, data: Any, path: str = 'faults') -> 'FaultSpec':
        """Build from a scenario's ``faults:`` mapping; unknown keys raise ValueError."""
        data = mapping(data, path)
        check_keys(data, path, (), tuple(f.name for f in fields(cls)))
        return cls(**dict(data))

    def to_dict(self) -> dict[str, float]:
        """Return the non-zero fields, as a scenario's ``faults:`` section."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name)}


NO_FAULTS = FaultSpec()

# Presets of the Monte Carlo benchmark (``--faults NAME``). 'degraded' is the target
# case: 30 % of the scans lost, 100 ms scan latency, 0.05 m odometry noise.
FAULT_PRESETS: dict[str, FaultSpec] = {
    'none': NO_FAULTS,
    'degraded': FaultSpec(lidar_drop_probability=0.3, scan_latency_s=0.1,
                          odometry_noise_std_m=0.05),
    'severe': FaultSpec(lidar_drop_probability=0.5, scan_latency_s=0.2,
                        point_dropout_fraction=0.3, odometry_noise_std_m=0.1,
                        odometry_velocity_noise_std_m_s=0.1, odometry_latency_s=0.05,
                        command_latency_s=0.05),
}
