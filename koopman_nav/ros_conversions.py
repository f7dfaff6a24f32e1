"""
The one module that converts ROS 2 messages to numpy arrays and back.

It imports message classes but not rclpy, so it is unit-tested without ``rclpy.init``.
PointCloud2 clouds are written as unorganised clouds of named float32 fields, little-endian.
They are read in any layout a LiDAR driver publishes (docs/lidar.md): organised or not, extra
fields, padding between fields or at row ends, any PointField datatype, either byte order;
``cloud_to_points`` also drops the drivers' no-return placeholders (NaN or (0, 0, 0)). A
malformed cloud raises a ValueError that names the problem (sensor_msgs_py is not available,
so this is the package's only PointCloud2 reader and writer).
"""

from __future__ import annotations

import array
from collections.abc import Mapping, Sequence
import json
import math

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, PoseStamped, TransformStamped, Twist
from koopman_nav.mavlink.frames import quaternion_xyzw_to_matrix
from koopman_nav.sim.uav import quaternion_from_z_axis
from koopman_nav.sim.world import MISSION_OUTCOMES, MissionStatus
from nav_msgs.msg import Odometry, Path
import numpy as np
from numpy.typing import ArrayLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

FLOAT32_BYTES = 4  # [bytes] size of a float32 field
NANOSECONDS_PER_SECOND = 1_000_000_000
PREDICTIONS_NAMESPACE = 'predictions'  # koopman_mpc's marker namespace of predicted paths
XYZ = ('x', 'y', 'z')
OBSTACLE_FIELDS = ('x', 'y', 'z', 'radius', 'vx', 'vy', 'vz')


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


def array_to_cloud(values: ArrayLike, field_names: Sequence[str], frame_id: str,
                   stamp_s: float) -> PointCloud2:
    """
    Return an unorganised PointCloud2 (height 1) of float32 fields.

    Parameters
    ----------
    values
        (N, F) numbers, one column per field.
    field_names
        The F field names, e.g. ('x', 'y', 'z').
    frame_id
        The header frame.
    stamp_s
        The header stamp [s].

    """
    data = np.ascontiguousarray(values, dtype='<f4')
    if data.ndim != 2 or data.shape[1] != len(field_names):
        raise ValueError(f'values: expected shape (N, {len(field_names)}), got {data.shape}')
    step = FLOAT32_BYTES * len(field_names)
    msg = PointCloud2(
        header=Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s)),
        height=1, width=data.shape[0], is_bigendian=False, point_step=step,
        row_step=step * data.shape[0], is_dense=bool(np.all(np.isfinite(data))),
        fields=[PointField(name=name, offset=FLOAT32_BYTES * index,
                           datatype=PointField.FLOAT32, count=1)
                for index, name in enumerate(field_names)])
    msg.data = array.array('B', data.tobytes())
    return msg


def points_to_cloud(points: ArrayLike, frame_id: str, stamp_s: float) -> PointCloud2:
    """Return a cloud with fields x y z float32 from (N, 3) points [m]."""
    return array_to_cloud(points, XYZ, frame_id, stamp_s)


# PointField datatype -> numpy type (sensor_msgs/PointField INT8 .. FLOAT64); the byte order
# comes from the cloud's is_bigendian.
POINT_FIELD_TYPES = {PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2',
                     PointField.UINT16: 'u2', PointField.INT32: 'i4', PointField.UINT32: 'u4',
                     PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8'}
POINT_FIELD_NAMES = {PointField.INT8: 'int8', PointField.UINT8: 'uint8',
                     PointField.INT16: 'int16', PointField.UINT16: 'uint16',
                     PointField.INT32: 'int32', PointField.UINT32: 'uint32',
                     PointField.FLOAT32: 'float32', PointField.FLOAT64: 'float64'}


def cloud_field_views(msg: PointCloud2, field_names: Sequence[str] = XYZ
                      ) -> list[NDArray[np.generic]]:
    """
    Zero-copy (height, width) views of the named fields of a PointCloud2, in its own types.

    Each view reads the message's data buffer in place with the field's offset, the cloud's
    point_step and row_step as strides (so row padding and bytes between fields are skipped
    without copying) and its byte order (is_bigendian). Any PointField datatype INT8..FLOAT64
    is read; a field must hold one value (count 1).

    Raises
    ------
    ValueError naming the problem when a field is missing, has an unknown datatype, a count
    other than 1 or does not fit in point_step, or row_step or the data length disagree with
    the layout.

    """
    fields = {field.name: field for field in msg.fields}
    order = '>' if msg.is_bigendian else '<'
    types = []
    for name in field_names:
        if name not in fields:
            raise ValueError(f'PointCloud2: missing field {name!r} (has {sorted(fields)})')
        field = fields[name]
        if field.datatype not in POINT_FIELD_TYPES:
            raise ValueError(f'PointCloud2: field {name!r} has an unknown datatype '
                             f'{field.datatype} (expected 1..8, INT8..FLOAT64)')
        if field.count != 1:
            raise ValueError(f'PointCloud2: field {name!r} is not a single '
                             f'{POINT_FIELD_NAMES[field.datatype]} (datatype {field.datatype}, '
                             f'count {field.count})')
        dtype = np.dtype(order + POINT_FIELD_TYPES[field.datatype])
        if field.offset + dtype.itemsize > msg.point_step:
            raise ValueError(f'PointCloud2: field {name!r} at offset {field.offset} does not '
                             f'fit in point_step {msg.point_step}')
        types.append((field.offset, dtype))
    if msg.row_step < msg.width * msg.point_step:
        raise ValueError(f'PointCloud2: row_step {msg.row_step} < width {msg.width} * '
                         f'point_step {msg.point_step}')
    expected = msg.row_step * msg.height
    if len(msg.data) != expected:
        raise ValueError(f'PointCloud2: data has {len(msg.data)} bytes, expected row_step * '
                         f'height = {expected}')
    shape = (msg.height, msg.width)
    if msg.width * msg.height == 0:
        return [np.zeros(shape, dtype) for _, dtype in types]
    return [np.ndarray(shape, dtype, buffer=msg.data, offset=offset,
                       strides=(msg.row_step, msg.point_step)) for offset, dtype in types]


def cloud_to_array(msg: PointCloud2, field_names: Sequence[str] = XYZ,
                   dtype: type = np.float32) -> NDArray[np.floating]:
    """
    Return the named fields of a PointCloud2 as a float32 (height * width, F) array.

    ``dtype``: another type to read them into, e.g. float64, in the same single copy. Rows are
    the points in the message's order (row by row for an organised cloud, invalid returns
    included: see :func:`cloud_to_points`). Fields of any datatype (INT8..FLOAT64) and either
    byte order are converted, in one copy into the result.

    Raises
    ------
    ValueError as :func:`cloud_field_views`.

    """
    views = cloud_field_views(msg, field_names)
    result = np.empty((msg.width * msg.height, len(field_names)), dtype=dtype)
    for column, view in enumerate(views):
        result[:, column] = view.reshape(-1)
    return result


def valid_points_mask(points: ArrayLike) -> NDArray[np.bool_]:
    """
    Return (N,) True for the real returns of (N, 3) points: finite and not exactly (0, 0, 0).

    LiDAR drivers keep a cloud organised by writing a placeholder where a beam saw nothing:
    NaN (velodyne_pointcloud's organised cloud, ouster-ros since 2024) or (0, 0, 0) (the
    Ouster SDK's earlier default, Livox sensors, unwritten cells of an organised cloud).
    """
    values = np.asarray(points)
    finite, nonzero = np.isfinite(values), values != 0
    # Column by column, not a reduction along axis 1: docs/design/nodes.md, "Conversions".
    return ((finite[:, 0] & finite[:, 1] & finite[:, 2])
            & (nonzero[:, 0] | nonzero[:, 1] | nonzero[:, 2]))


def cloud_to_points(msg: PointCloud2) -> NDArray[np.float32]:
    """
    Return the real returns of a LiDAR cloud: float32 (M, 3) x y z [m] in the cloud's frame.

    Reads any layout :func:`cloud_to_array` reads (organised or not, extra fields, padding,
    FLOAT64 or big-endian coordinates) and drops the no-return placeholders (NaN or inf
    coordinates and exact (0, 0, 0) points, see :func:`valid_points_mask`); the order of the
    kept points is the message's. ``is_dense`` is not trusted (drivers set it either way).

    Raises
    ------
    ValueError as :func:`cloud_field_views`.

    """
    points = cloud_to_array(msg, XYZ)
    mask = valid_points_mask(points)
    return points if mask.all() else points.compress(mask, axis=0)  # faster than [mask]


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


def mission_to_msg(status: MissionStatus) -> String:
    """
    Return the simulator's mission status as a std_msgs/String holding one JSON object.

    Keys: time_s, outcome, distance_to_goal_m, clearance_m, min_clearance_m (null when there is
    no obstacle), collisions, position [x, y z]. JSON keeps ``ros2 topic echo`` readable and
    needs no custom message package.
    """
    def finite_or_none(value: float) -> float | None:
        return float(value) if math.isfinite(value) else None

    return String(data=json.dumps({
        'time_s': float(status.time_s), 'outcome': status.outcome,
        'distance_to_goal_m': float(status.distance_to_goal_m),
        'clearance_m': finite_or_none(status.clearance_m),
        'min_clearance_m': finite_or_none(status.min_clearance_m),
        'collisions': int(status.collisions),
        'position': [float(c) for c in status.position]}))


def mission_from_msg(msg: String) -> MissionStatus:
    """Return the MissionStatus of :func:`mission_to_msg`; ValueError naming what is wrong."""
    try:
        data = json.loads(msg.data)
        status = MissionStatus(
            time_s=float(data['time_s']), outcome=str(data['outcome']),
            distance_to_goal_m=float(data['distance_to_goal_m']),
            clearance_m=math.inf if data['clearance_m'] is None else float(data['clearance_m']),
            min_clearance_m=(math.inf if data['min_clearance_m'] is None
                             else float(data['min_clearance_m'])),
            collisions=int(data['collisions']),
            position=np.array(data['position'], dtype=np.float64).reshape(3))
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
        raise ValueError(f'mission status: malformed JSON object ({error}): '
                         f'{msg.data[:200]!r}') from error
    if status.outcome not in MISSION_OUTCOMES:
        raise ValueError(f'mission status: outcome {status.outcome!r} not in {MISSION_OUTCOMES}')
    return status


CYCLE_KEYS = ('count', 'p50_ms', 'p99_ms', 'max_ms')
CYCLE_SUFFIX = ': cycle'  # a DiagnosticStatus name '<node>: cycle' carries its cycle times
MS_PER_S = 1e3


SERIES_KEYS = ('count', 'p50_ms', 'p95_ms', 'p99_ms', 'max_ms')
SERIES_PERCENTILES = (50.0, 95.0, 99.0)


def cycle_diagnostics(node_name: str, durations_s: Sequence[float], stamp_s: float,
                      count: int | None = None,
                      percentiles: Sequence[float] = (50.0, 99.0),
                      series: Mapping[str, tuple[Sequence[float], int]] | None = None
                      ) -> DiagnosticArray:
    """
    Return a /diagnostics message with one node's cycle times (count, p50, p99, max [ms]).

    The standard ROS diagnostics topic: any tool (rqt_runtime_monitor, the launcher) reads it.
    ``count`` is the number of cycles since the start (default: len(durations_s)); the
    percentiles are those of ``durations_s`` [s].

    ``series``: name -> (newest durations [s], count since the start) of the node's other
    timings (the stages of its cycle, its share of the end-to-end latency, the latency
    itself); each becomes one more status ``'<node>: <name>'`` with the keys
    :data:`SERIES_KEYS` (:func:`series_from_diagnostics` reads them).
    """
    msg = _cycle_diagnostics(node_name, durations_s, stamp_s, count, percentiles)
    for name, (values_s, total) in (series or {}).items():
        if name == CYCLE_SUFFIX[2:]:
            raise ValueError(f'series: {name!r} is the cycle status itself')
        msg.status.append(_series_status(node_name, name, values_s, total))
    return msg


def _series_status(node_name: str, name: str, values_s: Sequence[float], total: int
                   ) -> DiagnosticStatus:
    values = np.asarray(values_s, dtype=np.float64) * MS_PER_S
    if values.size:
        figures = [int(total), *np.percentile(values, SERIES_PERCENTILES), values.max()]
    else:
        figures = [int(total), math.nan, math.nan, math.nan, math.nan]
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=f'{node_name}: {name}',
                              message='timing', hardware_id=node_name)
    status.values = [KeyValue(key=key, value=f'{value:g}' if key != 'count' else str(value))
                     for key, value in zip(SERIES_KEYS, figures)]
    return status


def series_from_diagnostics(msg: DiagnosticArray, nodes: Sequence[str] | None = None
                            ) -> dict[str, dict[str, dict[str, float]]]:
    """
    Return {node: {series: {count, p50_ms, p95_ms, p99_ms, max_ms}}} of a /diagnostics message.

    The timing statuses (:func:`cycle_diagnostics`' ``series``); the cycle statuses, other
    statuses and unreadable values are skipped.
    """
    result: dict[str, dict[str, dict[str, float]]] = {}
    for status in msg.status:
        if status.message != 'timing' or ': ' not in status.name:
            continue
        node, name = status.name.split(': ', 1)
        if nodes is not None and node not in nodes:
            continue
        values = {}
        for item in status.values:
            try:
                values[item.key] = float(item.value)
            except ValueError:
                continue
        if set(SERIES_KEYS) <= set(values):
            result.setdefault(node, {})[name] = values
    return result


def _cycle_diagnostics(node_name: str, durations_s: Sequence[float], stamp_s: float,
                       count: int | None, percentiles: Sequence[float]) -> DiagnosticArray:
    values = np.asarray(durations_s, dtype=np.float64) * MS_PER_S
    total = values.size if count is None else int(count)
    if values.size:
        p50, p99 = np.percentile(values, percentiles)
        figures = [total, p50, p99, values.max()]
    else:
        figures = [total, math.nan, math.nan, math.nan]
    status = DiagnosticStatus(level=DiagnosticStatus.OK, name=node_name + CYCLE_SUFFIX,
                              message='cycle time', hardware_id=node_name)
    status.values = [KeyValue(key=key, value=f'{value:g}' if key != 'count' else str(value))
                     for key, value in zip(CYCLE_KEYS, figures)]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = seconds_to_stamp(stamp_s)
    return msg


def cycle_times_from_diagnostics(msg: DiagnosticArray) -> dict[str, dict[str, float]]:
    """
    Return {node: {count, p50_ms, p99_ms, max_ms}} of the cycle statuses in a /diagnostics.

    Other statuses and unreadable values are skipped.
    """
    result = {}
    for status in msg.status:
        if not status.name.endswith(CYCLE_SUFFIX):
            continue
        values = {}
        for item in status.values:
            try:
                values[item.key] = float(item.value)
            except ValueError:
                continue
        if set(CYCLE_KEYS) <= set(values):
            result[status.name[:-len(CYCLE_SUFFIX)]] = values
    return result


DETECTION_FIELDS = ('x', 'y', 'z', 'radius')
TRACK_FIELDS = ('id', 'age_s', 'x', 'y', 'z', 'radius')
MARKER_ALPHA = 0.5  # [-] opacity of the obstacle spheres
LABEL_HEIGHT_M = 0.3  # [m] text height of the id labels


PREDICTION_LINE_WIDTH_M = 0.05  # [m] width of a predicted-path line
PLANE_SIZE_M = 2.0  # [m] edge of the square that draws a constraint plane
PLANE_THICKNESS_M = 0.02  # [m]


def positions_to_path(positions: ArrayLike, frame_id: str, stamp_s: float) -> Path:
    """Return a nav_msgs/Path through ``positions`` (N, 3) [m] (identity orientations)."""
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    path = Path(header=header)
    for position in np.asarray(positions, dtype=float):
        pose = PoseStamped(header=header)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, position)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


def plan_to_markers(predicted_paths: Sequence[ArrayLike], plane_points: ArrayLike,
                    plane_normals: ArrayLike, frame_id: str, stamp_s: float) -> MarkerArray:
    """
    Return the MPC's view for RViz as a MarkerArray.

    A DELETEALL, each obstacle's predicted path (LINE_STRIP, ns 'predictions') and its chosen
    constraint plane (a thin square, ns 'constraints').

    Parameters
    ----------
    predicted_paths
        Per obstacle, (H + 1, 3) predicted centres [m].
    plane_points
        (M, 3) a point of each plane [m].
    plane_normals
        (M, 3) unit normals (the plane's side away from the obstacle is the allowed one).
    frame_id
        The header frame.
    stamp_s
        The header stamp [s].

    """
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for index, path in enumerate(predicted_paths):
        marker = Marker(header=header, type=Marker.LINE_STRIP, action=Marker.ADD, id=index,
                        ns=PREDICTIONS_NAMESPACE)
        marker.scale.x = PREDICTION_LINE_WIDTH_M
        marker.color.g, marker.color.a = 1.0, 1.0
        marker.pose.orientation.w = 1.0
        marker.points = [Point(x=float(x), y=float(y), z=float(z))
                         for x, y, z in np.asarray(path, dtype=float)]
        markers.append(marker)
    normals = np.asarray(plane_normals, dtype=float).reshape(-1, 3)
    for index, (point, normal) in enumerate(zip(np.asarray(plane_points, dtype=float)
                                                .reshape(-1, 3), normals)):
        marker = Marker(header=header, type=Marker.CUBE, action=Marker.ADD, id=index,
                        ns='constraints')
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = map(float,
                                                                                     point)
        q = quaternion_from_z_axis(normal / np.linalg.norm(normal))
        (marker.pose.orientation.x, marker.pose.orientation.y, marker.pose.orientation.z,
         marker.pose.orientation.w) = map(float, q)
        marker.scale.x = marker.scale.y = PLANE_SIZE_M
        marker.scale.z = PLANE_THICKNESS_M
        marker.color.b, marker.color.a = 1.0, MARKER_ALPHA
        markers.append(marker)
    return MarkerArray(markers=markers)


def tracks_to_markers(ids: ArrayLike, positions: ArrayLike, radii: ArrayLike, frame_id: str,
                      stamp_s: float, lifetime_s: float) -> MarkerArray:
    """
    Return a visualization_msgs/MarkerArray: a DELETEALL, then per track a sphere and a label.

    Parameters
    ----------
    ids
        (M,) track ids.
    positions
        (M, 3) [m].
    radii
        (M,) [m] (sphere diameter 2 r).
    frame_id
        The header frame.
    stamp_s
        The header stamp [s].
    lifetime_s
        The markers' lifetime [s].

    """
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    lifetime_ns = int(round(lifetime_s * NANOSECONDS_PER_SECOND))
    lifetime = Duration(sec=lifetime_ns // NANOSECONDS_PER_SECOND,
                        nanosec=lifetime_ns % NANOSECONDS_PER_SECOND)
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for track_id, position, radius in zip(np.asarray(ids), np.asarray(positions, dtype=float),
                                          np.asarray(radii, dtype=float)):
        for namespace, kind in (('obstacles', Marker.SPHERE), ('ids', Marker.TEXT_VIEW_FACING)):
            marker = Marker(header=header, ns=namespace, id=int(track_id), type=kind,
                            action=Marker.ADD, lifetime=lifetime)
            marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
                float(c) for c in position)
            marker.pose.orientation.w = 1.0
            if kind == Marker.SPHERE:
                marker.scale.x = marker.scale.y = marker.scale.z = 2.0 * float(radius)
                marker.color.r, marker.color.a = 1.0, MARKER_ALPHA
            else:
                marker.pose.position.z += float(radius) + LABEL_HEIGHT_M
                marker.scale.z = LABEL_HEIGHT_M
                marker.color.r = marker.color.g = marker.color.b = marker.color.a = 1.0
                marker.text = str(int(track_id))
            markers.append(marker)
    return MarkerArray(markers=markers)
