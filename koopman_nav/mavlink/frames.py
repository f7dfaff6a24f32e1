"""
ROS ENU/FLU <-> PX4 NED/FRD: the only place koopman_nav converts between the two conventions.

ROS (REP-103) uses an East-North-Up world frame and a Forward-Left-Up body frame; PX4 and
MAVLink use North-East-Down and Forward-Right-Down. For positions and velocities

    (x, y, z)_enu = (y, x, -z)_ned,

a permutation with a sign that is its own inverse. ENU yaw is zero at East and grows
counter-clockwise, NED yaw is zero at North and grows clockwise, so psi_enu = pi/2 - psi_ned
(again its own inverse). Attitudes are converted as rotation matrices,
R_enu_flu = P R_ned_frd F, with P the world and F the body change of axes.

Quaternions follow each side's convention: ROS (x, y, z, w), MAVLink (w, x, y, z).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

AXES = 3  # x, y, z
# World axes: ENU from NED (and NED from ENU: the matrix is symmetric and its own inverse).
_WORLD = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
# Body axes: FRD from FLU (and FLU from FRD).
_BODY = np.diag([1.0, -1.0, -1.0])
_HALF_PI = 0.5 * math.pi


def ned_to_enu(vector: ArrayLike) -> NDArray[np.float64]:
    """Convert a position or velocity (..., 3) from NED to ENU: (x, y, z)_enu = (y, x, -z)_ned."""
    v = _as_vectors(vector)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def enu_to_ned(vector: ArrayLike) -> NDArray[np.float64]:
    """Convert a position or velocity (..., 3) from ENU to NED (the same swap, an involution)."""
    return ned_to_enu(vector)


def wrap_angle(angle: float) -> float:
    """Return the angle in [-pi, pi) [rad]."""
    return (float(angle) + math.pi) % (2.0 * math.pi) - math.pi


def yaw_ned_to_enu(yaw_ned: float) -> float:
    """ENU yaw (zero East, counter-clockwise) from NED yaw (zero North, clockwise) [rad]."""
    return wrap_angle(_HALF_PI - float(yaw_ned))


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """NED yaw from ENU yaw [rad] (the same map: it is an involution)."""
    return yaw_ned_to_enu(yaw_enu)


def euler_ned_frd_to_quaternion_enu_flu(roll: float, pitch: float,
                                        yaw: float) -> NDArray[np.float64]:
    """
    Return the ROS orientation (x, y, z, w) of FLU in ENU from MAVLink ATTITUDE angles [rad].

    ``roll``, ``pitch``, ``yaw`` are the Z-Y-X Euler angles of the FRD body in NED, as in
    MAVLink ATTITUDE.
    """
    return matrix_to_quaternion_xyzw(_WORLD @ _euler_zyx_matrix(roll, pitch, yaw) @ _BODY)


def quaternion_enu_flu_to_euler_ned_frd(q_xyzw: ArrayLike) -> tuple[float, float, float]:
    """(roll, pitch, yaw) [rad] of FRD in NED from a ROS orientation (x, y, z, w) in ENU."""
    r = _WORLD @ quaternion_xyzw_to_matrix(q_xyzw) @ _BODY
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    return (math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0]))


def mavlink_quaternion_to_enu_flu(q_wxyz: ArrayLike) -> NDArray[np.float64]:
    """
    Return the ROS orientation (x, y, z, w) from a MAVLink quaternion (w, x, y, z).

    The MAVLink quaternion is that of FRD in NED (ATTITUDE_QUATERNION.q, ODOMETRY.q).
    """
    w, x, y, z = np.asarray(q_wxyz, dtype=float)
    return matrix_to_quaternion_xyzw(_WORLD @ quaternion_xyzw_to_matrix([x, y, z, w]) @ _BODY)


def quaternion_xyzw_to_matrix(q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """Return the rotation matrix of a quaternion (x, y, z, w); it need not be normalised."""
    q = np.asarray(q_xyzw, dtype=float)
    norm = np.linalg.norm(q)
    if q.shape != (4,) or not np.isfinite(norm) or norm == 0.0:
        raise ValueError(f'quaternion: expected 4 finite numbers, not all zero, got {q}')
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def matrix_to_quaternion_xyzw(r: ArrayLike) -> NDArray[np.float64]:
    """Return the unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd)."""
    m = np.asarray(r, dtype=float)
    trace = np.trace(m)
    # Divide by the largest of the four candidates for a well-conditioned result.
    candidates = (trace, m[0, 0], m[1, 1], m[2, 2])
    largest = int(np.argmax(candidates))
    if largest == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    elif largest == 1:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [s / 4, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif largest == 2:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, s / 4, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, s / 4, (m[1, 0] - m[0, 1]) / s]
    quaternion = np.asarray(q)
    quaternion /= np.linalg.norm(quaternion)
    return -quaternion if quaternion[3] < 0 else quaternion


def _euler_zyx_matrix(roll: float, pitch: float, yaw: float) -> NDArray[np.float64]:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr]])


def _as_vectors(vector: ArrayLike) -> NDArray[np.float64]:
    v = np.asarray(vector, dtype=float)
    if v.ndim == 0 or v.shape[-1] != AXES:
        raise ValueError(f'expected vectors of shape (..., 3), got shape {v.shape}')
    return v
