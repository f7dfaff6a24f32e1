"""
Message <-> numpy conversions, without rclpy.init.

Round trips, malformed clouds, and the PointCloud2 layouts of the Ouster, Velodyne and Livox
ROS 2 drivers.
"""

import array
import math
import struct
import subprocess
import sys

from geometry_msgs.msg import Twist
from koopman_nav import ros_conversions as conv
from lidar_layouts import (driver_cloud, LIVOX_LAYOUT, LIVOX_POINT_STEP, OUSTER_LAYOUT,
                           OUSTER_POINT_STEP, VELODYNE_LAYOUT, VELODYNE_POINT_STEP)
import numpy as np
import pytest
from sensor_msgs.msg import PointCloud2, PointField


@pytest.mark.process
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


def test_odometry_twist_is_in_the_child_frame_as_nav_msgs_says():
    """
    Check that the odometry twist is in child_frame_id (base_link), as REP-105 and nav_msgs say.

    Facing north (yaw 90 degrees), a velocity east in map is -y in the body frame (FLU: y is
    left).
    """
    yaw = math.pi / 2
    north = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    msg = conv.odometry_from_state([0, 0, 2], [1.0, 0.0, 0.5], north, 1.0)
    linear = msg.twist.twist.linear
    assert [linear.x, linear.y, linear.z] == pytest.approx([0.0, -1.0, 0.5])
    _, velocity, _, _ = conv.odometry_to_arrays(msg)
    assert velocity == pytest.approx([1.0, 0.0, 0.5])  # back in map for every consumer
    msg.pose.pose.orientation.w = 0.0
    msg.pose.pose.orientation.z = 0.0  # a degenerate quaternion: the velocity is unusable
    assert not np.all(np.isfinite(conv.odometry_to_arrays(msg)[1]))


def test_mission_status_round_trips_and_malformed_status_is_rejected():
    from koopman_nav.sim import MissionStatus
    from std_msgs.msg import String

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


def test_plan_markers_draw_each_steps_calibrated_radius():
    paths = [np.column_stack([np.arange(4.0), np.zeros(4), np.full(4, 2.0)]),
             np.zeros((4, 3))]
    radii = [np.array([0.0, 0.1, 0.2, np.nan]), None]  # mu = 0 and a non-finite step: skipped
    markers = conv.plan_to_markers(paths, np.zeros((0, 3)), np.zeros((0, 3)), 'map', 1.0,
                                   radii).markers
    spheres = [m for m in markers if m.ns == conv.PREDICTION_RADIUS_NAMESPACE]
    assert [m.scale.x for m in spheres] == pytest.approx([0.2, 0.4])
    assert [m.pose.position.x for m in spheres] == [1.0, 2.0]
    assert len({m.id for m in spheres}) == 2 and all(m.type == m.SPHERE for m in spheres)
    without = conv.plan_to_markers(paths, np.zeros((0, 3)), np.zeros((0, 3)), 'map', 1.0)
    assert not [m for m in without.markers if m.ns == conv.PREDICTION_RADIUS_NAMESPACE]


# --- Real LiDAR drivers' layouts ------------------------------------------------------------
# Each layout is copied from the driver's source (cited in lidar_layouts.py), packed with numpy
# structured arrays (or struct) independently of the reader, then read back.


def _scan_grid(rng, beams, columns, no_return_fraction=0.2):
    """(beams * columns, 3) points of a spinning LiDAR, row = beam, and the no-return mask."""
    elevation = np.deg2rad(np.linspace(-22.5, 22.5, beams))[:, None]
    azimuth = np.linspace(0.0, 2 * np.pi, columns, endpoint=False)[None, :]
    distance = rng.uniform(1.0, 60.0, size=(beams, columns))
    points = np.stack([distance * np.cos(elevation) * np.cos(azimuth),
                       distance * np.cos(elevation) * np.sin(azimuth),
                       distance * np.sin(elevation) * np.ones_like(azimuth)], axis=-1)
    no_return = rng.random((beams, columns)) < no_return_fraction
    return points.reshape(-1, 3).astype(np.float32), no_return.reshape(-1), distance.reshape(-1)


# A beam without a return: ouster-ros since v0.13.0 (2024) writes NaN x y z
# (src/impl/cartesian.h; CHANGELOG "[BREAKING]: Set xyz values ... to NaNs when range is
# zero"); the Ouster SDK's cartesianT before it wrote (0, 0, 0) (ouster-sdk issue #429: "0 in
# the range gets mapped to 0,0,0").
@pytest.mark.parametrize('placeholder', [math.nan, 0.0])
def test_an_organised_ouster_os1_128_cloud_is_read(rng, placeholder):
    beams, columns = 128, 1024
    points, no_return, distance = _scan_grid(rng, beams, columns)
    points[no_return] = placeholder
    count = beams * columns
    values = {'x': points[:, 0], 'y': points[:, 1], 'z': points[:, 2],
              'intensity': rng.uniform(0, 3000, count),
              't': np.tile(np.arange(columns, dtype=np.uint32) * 97_656, beams),  # [ns]
              'reflectivity': rng.integers(0, 256, count),
              'ring': np.repeat(np.arange(beams), columns),
              'ambient': rng.integers(0, 65536, count),
              'range': np.where(no_return, 0, np.round(distance * 1000)).astype(np.uint32)}
    msg = driver_cloud(OUSTER_LAYOUT, OUSTER_POINT_STEP, values, beams, columns)
    assert len(msg.data) == count * 48 and msg.row_step == columns * 48

    xyz = conv.cloud_to_array(msg)
    assert xyz.dtype == np.float32 and xyz.shape == (count, 3)
    assert np.array_equal(xyz, points, equal_nan=True)  # every cell, row by row
    names = ('ring', 'range', 'reflectivity', 'ambient', 'intensity', 't')
    extra = conv.cloud_to_array(msg, names)
    for column, name in enumerate(names):
        assert np.array_equal(extra[:, column], np.asarray(values[name]).astype(np.float32))
    assert extra[columns, 0] == 1.0 and extra[count - 1, 0] == beams - 1

    kept = conv.cloud_to_points(msg)
    assert np.array_equal(kept, points[~no_return])
    assert kept.shape[0] == count - no_return.sum() > 0.75 * count


def test_an_organised_velodyne_vlp16_cloud_with_nan_returns_is_read(rng):
    lasers, firings = 16, 1808
    points, no_return, _ = _scan_grid(rng, firings, lasers)  # row = firing, column = laser
    intensity = rng.uniform(0, 255, points.shape[0]).astype(np.float32)
    points[no_return] = math.nan
    intensity[no_return] = math.nan
    unwritten = np.zeros(points.shape[0], bool)
    unwritten[-5:] = True  # the last cells of the scan were never written
    points[unwritten] = 0.0
    intensity[unwritten] = 0.0
    time = np.repeat(np.arange(firings) * 55.296e-6, lasers).astype(np.float32)  # [s]
    values = {'x': points[:, 0], 'y': points[:, 1], 'z': points[:, 2], 'intensity': intensity,
              'ring': np.tile(np.arange(lasers), firings), 'time': time}
    msg = driver_cloud(VELODYNE_LAYOUT, VELODYNE_POINT_STEP, values, firings, lasers)
    assert msg.row_step == lasers * 22 and not msg.is_dense

    assert np.array_equal(conv.cloud_to_array(msg), points, equal_nan=True)
    rings_times = conv.cloud_to_array(msg, ('ring', 'time'))
    assert np.array_equal(rings_times[:, 0], values['ring'].astype(np.float32))
    assert np.array_equal(rings_times[:, 1], time)
    valid = ~no_return & ~unwritten
    assert np.array_equal(conv.cloud_to_points(msg), points[valid])


def test_an_unorganised_velodyne_cloud_is_read(rng):
    points, no_return, _ = _scan_grid(rng, 100, 16)
    points = points[~no_return]
    values = {'x': points[:, 0], 'y': points[:, 1], 'z': points[:, 2],
              'intensity': np.full(len(points), 7.0), 'ring': np.arange(len(points)) % 16,
              'time': np.linspace(0.0, 0.1, len(points))}
    msg = driver_cloud(VELODYNE_LAYOUT, VELODYNE_POINT_STEP, values, 1, len(points),
                       is_dense=True)
    assert np.array_equal(conv.cloud_to_points(msg), points)
    assert np.array_equal(conv.cloud_to_array(msg, ('intensity',))[:, 0],
                          np.full(len(points), 7.0, np.float32))


def test_a_livox_mid360_cloud_with_zero_returns_is_read(rng):
    count = 20_000
    points = rng.uniform(-40.0, 40.0, size=(count, 3)).astype(np.float32)
    no_return = rng.random(count) < 0.1
    points[no_return] = 0.0
    points[7] = (0.0, 0.0, 2.5)  # a real return on the z axis is not a placeholder
    no_return[7] = False
    timestamp = 1.7e18 + np.arange(count) * 5000.0  # [ns] as a float64 (offset_time)
    values = {'x': points[:, 0], 'y': points[:, 1], 'z': points[:, 2],
              'intensity': rng.integers(0, 256, count), 'tag': rng.integers(0, 4, count),
              'line': np.arange(count) % 4, 'timestamp': timestamp}
    msg = driver_cloud(LIVOX_LAYOUT, LIVOX_POINT_STEP, values, 1, count, is_dense=True)
    assert msg.point_step == 26 and msg.row_step == count * 26

    assert np.array_equal(conv.cloud_to_array(msg), points)
    kept = conv.cloud_to_points(msg)
    assert np.array_equal(kept, points[~no_return]) and [0.0, 0.0, 2.5] in kept.tolist()
    tag_line_time = conv.cloud_to_array(msg, ('tag', 'line', 'timestamp'))
    assert np.array_equal(tag_line_time[:, 1], values['line'].astype(np.float32))
    assert np.array_equal(tag_line_time[:, 2], timestamp.astype(np.float32))


def test_a_big_endian_float64_cloud_with_row_padding_is_read():
    """
    Check that a big-endian FLOAT64 cloud with row padding is read.

    x y z FLOAT64 big-endian and an INT16 field, 3 rows of 2 points, 5 bytes after each row;
    packed with struct so the reader is checked against an independent writer.
    """
    points = [(1.5, -2.25, 3.0), (math.nan, math.nan, math.nan), (0.0, 0.0, 0.0),
              (1e-3, 123456.789, -7.0), (-0.5, 0.25, 1e6), (4.0, 5.0, 6.0)]
    labels = [-3, 0, 7, 300, -32768, 32767]
    point_step, width, height, padding = 28, 2, 3, 5
    data = bytearray()
    for row in range(height):
        for column in range(width):
            index = row * width + column
            data += struct.pack('>dddh2x', *points[index], labels[index])
        data += b'\x00' * padding
    msg = PointCloud2(height=height, width=width, point_step=point_step, is_bigendian=True,
                      row_step=width * point_step + padding, is_dense=False, fields=[
                          PointField(name='label', offset=24, datatype=PointField.INT16,
                                     count=1)] + [
                          PointField(name=name, offset=8 * index, datatype=PointField.FLOAT64,
                                     count=1) for index, name in enumerate('xyz')])
    msg.data = array.array('B', bytes(data))

    expected = np.array(points, dtype=np.float32)
    assert np.array_equal(conv.cloud_to_array(msg), expected, equal_nan=True)
    assert conv.cloud_to_array(msg, ('label',))[:, 0].tolist() == labels
    assert np.array_equal(conv.cloud_to_points(msg), expected[[0, 3, 4, 5]])
    little = bytearray()
    for index in range(width * height):
        little += struct.pack('<dddh2x', *points[index], labels[index])
        if index % width == width - 1:
            little += b'\x00' * padding
    msg.is_bigendian, msg.data = False, array.array('B', bytes(little))
    assert np.array_equal(conv.cloud_to_array(msg), expected, equal_nan=True)


def test_the_fields_are_read_in_place_and_converted_in_one_copy():
    msg = conv.points_to_cloud(np.arange(12.0).reshape(4, 3), 'lidar', 0.0)
    x, z = conv.cloud_field_views(msg, ('x', 'z'))
    assert x.shape == (1, 4) and np.shares_memory(x, np.frombuffer(msg.data, np.uint8))
    msg.data[0:4] = array.array('B', struct.pack('<f', -1.0))
    assert x[0, 0] == -1.0 and z[0, 3] == 11.0
    result = conv.cloud_to_array(msg, ('z', 'x'))
    assert result.flags.c_contiguous and not np.shares_memory(result, x)
    assert result[:, 1].tolist() == [-1.0, 3.0, 6.0, 9.0]
    empty = conv.points_to_cloud(np.zeros((0, 3)), 'lidar', 0.0)
    assert conv.cloud_to_points(empty).shape == (0, 3)


def test_valid_points_mask_drops_only_placeholders():
    points = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, -0.0], [math.nan, 1.0, 1.0],
                       [1.0, math.inf, 1.0], [0.0, 0.0, 1e-6], [-2.0, 0.0, 0.0]])
    assert conv.valid_points_mask(points).tolist() == [False, False, False, False, True, True]
