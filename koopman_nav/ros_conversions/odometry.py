"""nav_msgs/Odometry, geometry_msgs/TransformStamped and Twist <-> numpy (REP-103 frames)."""

from __future__ import annotations

from geometry_msgs.msg import TransformStamped, Twist
from koopman_nav.mavlink.frames import quaternion_xyzw_to_matrix
from koopman_nav.ros_conversions.stamps import seconds_to_stamp, stamp_to_seconds
from nav_msgs.msg import Odometry
import numpy as np
from numpy.typing import ArrayLike, NDArray


def odometry_from_state(position: ArrayLike, velocity: ArrayLike, orientation_xyzw: ArrayLike,
                        stamp_s: float, frame_id: str = 'map',
                        child_frame_id: str = 'base_link') -> Odometry:
    """
    Return a nav_msgs/Odometry: pose and twist of the UAV, as nav_msgs defines them.

    Parameters
    ----------
    position
        (3,) [m] in ``frame_id``.
    velocity
        (3,) [m/s] in ``frame_id``, written into the twist in ``child_frame_id`` (nav_msgs:
        the twist is in the child frame), i.e. rotated by the inverse of the orientation.
    orientation_xyzw
        (4,) of the child in the parent.
    stamp_s
        The header stamp [s].
    frame_id
        The parent frame.
    child_frame_id
        The child frame.

    """
    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(stamp_s)
    msg.child_frame_id = child_frame_id
    p, v, q = (np.asarray(a, dtype=float) for a in (position, velocity, orientation_xyzw))
    pose = msg.pose.pose
    pose.position.x, pose.position.y, pose.position.z = (float(c) for c in p)
    (pose.orientation.x, pose.orientation.y, pose.orientation.z,
     pose.orientation.w) = (float(c) for c in q)
    linear = msg.twist.twist.linear
    linear.x, linear.y, linear.z = (float(c) for c in _child_rotation(q).T @ v)
    return msg


def _child_rotation(orientation_xyzw: NDArray[np.float64]) -> NDArray[np.float64]:
    """
    Return the rotation of the child frame in the parent.

    All-NaN for a degenerate quaternion, so a velocity rotated by it is non-finite and
    consumers drop it.
    """
    try:
        return quaternion_xyzw_to_matrix(orientation_xyzw)
    except ValueError:
        return np.full((3, 3), np.nan)


def transform_from_pose(position: ArrayLike, orientation_xyzw: ArrayLike, stamp_s: float,
                        frame_id: str, child_frame_id: str) -> TransformStamped:
    """Return the geometry_msgs/TransformStamped of ``child_frame_id`` in ``frame_id``."""
    msg = TransformStamped()
    msg.header.frame_id = frame_id
    msg.header.stamp = seconds_to_stamp(stamp_s)
    msg.child_frame_id = child_frame_id
    t, q = msg.transform.translation, msg.transform.rotation
    t.x, t.y, t.z = (float(c) for c in np.asarray(position, dtype=float))
    q.x, q.y, q.z, q.w = (float(c) for c in np.asarray(orientation_xyzw, dtype=float))
    return msg


def odometry_to_arrays(msg: Odometry) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                               NDArray[np.float64], float]:
    """
    Return (position (3,), velocity (3,), orientation xyzw (4,), stamp [s]) of an Odometry.

    All in its parent frame (``map``): the twist, which nav_msgs puts in the child frame, is
    rotated back by the orientation (non-finite if that quaternion is degenerate).
    """
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    v = msg.twist.twist.linear
    orientation = np.array([q.x, q.y, q.z, q.w])
    velocity_child = np.array([v.x, v.y, v.z])
    return (np.array([p.x, p.y, p.z]), _child_rotation(orientation) @ velocity_child,
            orientation, stamp_to_seconds(msg.header.stamp))


def twist_to_velocity(msg: Twist) -> NDArray[np.float64]:
    """Return the linear part of a Twist as a (3,) velocity [m/s]; ValueError if not finite."""
    velocity = np.array([msg.linear.x, msg.linear.y, msg.linear.z], dtype=float)
    if not np.all(np.isfinite(velocity)):
        raise ValueError(f'Twist.linear: expected finite values, got {velocity.tolist()}')
    return velocity


def velocity_to_twist(velocity: ArrayLike) -> Twist:
    """Return a Twist whose linear part is ``velocity`` (3,) [m/s]."""
    msg = Twist()
    msg.linear.x, msg.linear.y, msg.linear.z = (float(c) for c in np.asarray(velocity))
    return msg
