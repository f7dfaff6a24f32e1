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
    (lambda m: setattr(m, 'fields', m.fields[:2]), "missing field 'z'"),
    (lambda m: setattr(m.fields[1], 'datatype', 9), "field 'y' has an unknown datatype 9"),
    (lambda m: setattr(m.fields[1], 'datatype', 0), "field 'y' has an unknown datatype 0"),
    (lambda m: setattr(m.fields[2], 'datatype', PointField.FLOAT64),
     "field 'z' at offset 8 does not fit in point_step 12"),
    (lambda m: setattr(m.fields[2], 'count', 3), "field 'z' is not a single float32"),
    (lambda m: setattr(m.fields[2], 'count', 0), "field 'z' is not a single float32"),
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


def test_mission_status_round_trips_and_malformed_status_is_rejected():
    from std_msgs.msg import String

    from koopman_nav.sim import MissionStatus

    status = MissionStatus(time_s=3.2, outcome='collision', distance_to_goal_m=4.5,
                           clearance_m=-0.1, min_clearance_m=-0.2, collisions=2,
                           position=np.array([1.0, 2.0, 3.0]))
    back = conv.mission_from_msg(conv.mission_to_msg(status))
    assert back.outcome == 'collision' and back.finished and back.collisions == 2
    assert back.position.tolist() == [1.0, 2.0, 3.0] and back.min_clearance_m == -0.2
    free = MissionStatus(0.0, 'flying', 1.0, math.inf, math.inf, 0, np.zeros(3))
    assert math.isinf(conv.mission_from_msg(conv.mission_to_msg(free)).clearance_m)
    for text in ('not json', '{"time_s": 1}', conv.mission_to_msg(status).data.replace(
            'collision', 'crashed')):
        with pytest.raises(ValueError, match='mission status'):
            conv.mission_from_msg(String(data=text))


def test_cycle_diagnostics_round_trip():
    msg = conv.cycle_diagnostics('perception_module', [0.001, 0.002, 0.004], 2.0, count=10)
    figures = conv.cycle_times_from_diagnostics(msg)['perception_module']
    assert figures['count'] == 10 and figures['p50_ms'] == pytest.approx(2.0)
    assert figures['max_ms'] == pytest.approx(4.0) and figures['p99_ms'] <= 4.0
    msg.status[0].name = 'other status'
    assert conv.cycle_times_from_diagnostics(msg) == {}


def test_plan_markers_hold_paths_and_constraint_planes():
    paths = [np.column_stack([np.arange(4.0), np.zeros(4), np.full(4, 2.0)])]
    normal = np.array([[0.0, -1.0, 0.0]])
    markers = conv.plan_to_markers(paths, [[1.0, -1.0, 2.0]], normal, 'map', 1.0).markers
    assert [m.ns for m in markers[1:]] == ['predictions', 'constraints']
    assert len(markers[1].points) == 4 and markers[1].header.frame_id == 'map'
    plane = markers[2]
    q = np.array([plane.pose.orientation.x, plane.pose.orientation.y,
                  plane.pose.orientation.z, plane.pose.orientation.w])
    # The square's thin axis (its local z) is the plane's normal.
    x, y, z, w = q
    local_z = np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])
    assert local_z == pytest.approx(normal[0])
    path = conv.positions_to_path(paths[0], 'map', 1.0)
    assert len(path.poses) == 4 and path.poses[3].pose.position.x == 3.0
