"""
The LiDAR's mount on the airframe: the ``base_link -> lidar`` transform (REP-103 FLU).

One frozen dataclass shared by the simulator (where it casts the rays from) and perception
(which puts the returns into ``map`` with it), so the two agree by construction. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from koopman_nav.mavlink.frames import matrix_to_quaternion_xyzw, quaternion_xyzw_to_matrix
from koopman_nav.validation import axes, finite
import numpy as np
from numpy.typing import ArrayLike, NDArray


@dataclass(frozen=True)
class SensorMount:
    """
    Where the sensor sits on ``base_link``.

    translation_m: (x, y, z) of the sensor origin in ``base_link`` [m] (x forward, y left, z up).
    rpy_deg: its roll, pitch, yaw relative to ``base_link`` [deg] (extrinsic x-y-z, i.e.
        R = Rz(yaw) Ry(pitch) Rx(roll), as tf2 and URDF take them).
    """

    translation_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, ...] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ('translation_m', 'rpy_deg'):
            object.__setattr__(self, name, axes(getattr(self, name), name, finite))

    def rotation(self) -> NDArray[np.float64]:
        """(3, 3): sensor axes expressed in ``base_link``."""
        roll, pitch, yaw = (math.radians(a) for a in self.rpy_deg)
        cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch),
                                  math.sin(pitch), math.cos(yaw), math.sin(yaw))
        rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
        ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
        rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
        return rz @ ry @ rx

    def quaternion_xyzw(self) -> NDArray[np.float64]:
        """Return the mount's rotation as a unit quaternion (x, y, z, w), for /tf_static."""
        return matrix_to_quaternion_xyzw(self.rotation())

    def sensor_pose(self, base_position: ArrayLike, base_orientation_xyzw: ArrayLike
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Return the sensor's position (3,) and orientation xyzw (4,) in ``map``."""
        base_rotation = quaternion_xyzw_to_matrix(base_orientation_xyzw)
        position = np.asarray(base_position, dtype=float) + base_rotation @ np.asarray(
            self.translation_m)
        return position, matrix_to_quaternion_xyzw(base_rotation @ self.rotation())

    @classmethod
    def from_parameters(cls, parameters, prefix: str = 'lidar_mount') -> 'SensorMount':
        """From flat ROS parameters ``prefix.translation_m`` and ``prefix.rpy_deg``."""
        return cls(tuple(parameters[f'{prefix}.translation_m']),
                   tuple(parameters[f'{prefix}.rpy_deg']))
