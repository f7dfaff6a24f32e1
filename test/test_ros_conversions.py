"""Message <-> numpy conversions, without rclpy.init: round trips and malformed clouds."""

import array
import math
import subprocess
import sys

from geometry_msgs.msg import Twist
import numpy as np
import pytest
from sensor_msgs.msg import PointField

from koopman_nav import ros_conversions as conv


def test_the_module_does_not_import_rclpy():
    probe = 'import sys, koopman_nav.ros_conversions; print("rclpy" in sys.modules)'
    result = subprocess.run([sys.executable, '-c', probe], capture_output=True, text=True,
                            check=True, timeout=120)
    assert result.stdout.strip() == 'False'


def test_points_round_trip(rng):
    points = rng.normal(size=(500, 3)).astype(np.float32)
    msg = conv.points_to_cloud(points, 'lidar', 12.25)
    assert msg.header.frame_id == 'lidar' and conv.stamp_to_seconds(msg.header.stamp) == 12.25
    assert msg.width == 500 and msg.point_step == 12 and [f.name for f in msg.fields] == [
        'x', 'y', 'z']
    assert np.array_equal(conv.cloud_to_array(msg), points)
    empty = conv.points_to_cloud(np.zeros((0, 3)), 'lidar', 0.0)
    assert conv.cloud_to_array(empty).shape == (0, 3)


def test_named_fields_padding_and_subsets(rng):
    values = rng.normal(size=(20, 7))
    msg = conv.array_to_cloud(values, conv.OBSTACLE_FIELDS, 'map', 1.0)
    assert np.allclose(conv.cloud_to_array(msg, conv.OBSTACLE_FIELDS), values, atol=1e-6)
    assert np.allclose(conv.cloud_to_array(msg, ('radius', 'x')), values[:, [3, 0]], atol=1e-6)
    # an organised cloud with row padding, like a driver may publish
    padded = conv.array_to_cloud(values[:6, :3], conv.XYZ, 'lidar', 0.0)
    raw = np.frombuffer(bytes(padded.data), np.uint8).reshape(2, 36)
    padded.height, padded.width, padded.row_step = 2, 3, 40
    padded.data = array.array('B', np.hstack([raw, np.zeros((2, 4), np.uint8)]).tobytes())
    assert np.allclose(conv.cloud_to_array(padded), values[:6, :3], atol=1e-6)


def _broken(change):
    msg = conv.points_to_cloud(np.ones((4, 3)), 'lidar', 0.0)
    change(msg)
    return msg


@pytest.mark.parametrize('change, message', [
    (lambda m: setattr(m, 'is_bigendian', True), 'big-endian'),
    (lambda m: setattr(m, 'fields', m.fields[:2]), "missing field 'z'"),
    (lambda m: setattr(m.fields[1], 'datatype', PointField.FLOAT64), "field 'y' is not a"),
    (lambda m: setattr(m.fields[2], 'count', 3), "field 'z' is not a single float32"),
    (lambda m: setattr(m, 'point_step', 8), 'does not fit in point_step'),
    (lambda m: setattr(m, 'data', m.data[:-1]), 'data has 47 bytes, expected'),
    (lambda m: setattr(m, 'row_step', 12), 'row_step 12 < width 4'),
])
def test_malformed_clouds_are_rejected_with_the_reason(change, message):
    with pytest.raises(ValueError, match=message):
        conv.cloud_to_array(_broken(change))


def test_odometry_twist_and_stamps_round_trip():
    msg = conv.odometry_from_state([1, 2, 3], [0.1, -0.2, 0.3], [0, 0, 0.6, 0.8], 3.5)
    assert msg.header.frame_id == 'map' and msg.child_frame_id == 'base_link'
    position, velocity, orientation, stamp_s = conv.odometry_to_arrays(msg)
    assert position.tolist() == [1, 2, 3] and velocity == pytest.approx([0.1, -0.2, 0.3])
    assert orientation == pytest.approx([0, 0, 0.6, 0.8]) and stamp_s == 3.5
    assert conv.twist_to_velocity(conv.velocity_to_twist([1.0, -2.0, 0.5])).tolist() == [
        1.0, -2.0, 0.5]
    bad = Twist()
    bad.linear.y = math.nan
    with pytest.raises(ValueError, match='finite'):
        conv.twist_to_velocity(bad)
    stamp = conv.seconds_to_stamp(7.000000001)
    assert (stamp.sec, stamp.nanosec) == (7, 1)
    with pytest.raises(ValueError):
        conv.seconds_to_stamp(-1.0)
