"""
PointCloud2 <-> numpy: the graph's clouds and any LiDAR driver's layout.

Clouds are written as unorganised clouds of named float32 fields, little-endian. They are read
in any layout a LiDAR driver publishes (docs/lidar.md): organised or not, extra fields,
padding between fields or at row ends, any PointField datatype, either byte order;
``cloud_to_points`` also drops the drivers' no-return placeholders (NaN or (0, 0, 0)). A
malformed cloud raises a ValueError that names the problem (sensor_msgs_py is not available,
so this is the package's only PointCloud2 reader and writer).
"""

from __future__ import annotations

import array
from collections.abc import Sequence

from koopman_nav.ros_conversions.stamps import seconds_to_stamp
import numpy as np
from numpy.typing import ArrayLike, NDArray
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

FLOAT32_BYTES = 4  # [bytes] size of a float32 field
XYZ = ('x', 'y', 'z')
OBSTACLE_FIELDS = ('x', 'y', 'z', 'radius', 'vx', 'vy', 'vz')
DETECTION_FIELDS = ('x', 'y', 'z', 'radius')
TRACK_FIELDS = ('id', 'age_s', 'x', 'y', 'z', 'radius')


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
