"""
PointCloud2 layouts of real LiDAR drivers and an independent writer for them.

The layouts are copied from the drivers' sources (cited per layout); the writer packs values
into them with numpy structured arrays, independently of koopman_nav.ros_conversions' reader.
Used by test_ros_conversions and test_perception.
"""

import array

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

NUMPY_TYPES = {PointField.INT8: 'i1', PointField.UINT8: 'u1', PointField.INT16: 'i2',
               PointField.UINT16: 'u2', PointField.INT32: 'i4', PointField.UINT32: 'u4',
               PointField.FLOAT32: 'f4', PointField.FLOAT64: 'f8'}


def driver_cloud(layout, point_step, columns, height, width, row_padding=0, bigendian=False,
                 is_dense=False):
    """
    Build a PointCloud2 with ``layout`` [(name, datatype, offset)] holding ``columns``.

    ``columns`` is {name: (height * width,) array} (points row by row); ``row_padding`` bytes
    follow each row.
    """
    order = '>' if bigendian else '<'
    dtype = np.dtype({'names': [name for name, _, _ in layout],
                      'formats': [order + NUMPY_TYPES[kind] for _, kind, _ in layout],
                      'offsets': [offset for _, _, offset in layout], 'itemsize': point_step})
    records = np.zeros(height * width, dtype)
    for name, values in columns.items():
        records[name] = values
    rows = records.view(np.uint8).reshape(height, width * point_step)
    rows = np.hstack([rows, np.full((height, row_padding), 0xAB, np.uint8)])
    msg = PointCloud2(height=height, width=width, point_step=point_step,
                      row_step=width * point_step + row_padding, is_bigendian=bigendian,
                      is_dense=is_dense,
                      fields=[PointField(name=name, offset=offset, datatype=kind, count=1)
                              for name, kind, offset in layout])
    msg.data = array.array('B', rows.tobytes())
    return msg


# ouster-lidar/ouster-ros, ouster-ros/include/ouster_ros/os_point.h (jazzy-devel): the default
# point_type 'original', ouster_ros::Point, EIGEN_ALIGN16 { PCL_ADD_POINT4D (x y z + 4 bytes);
# float intensity; uint32_t t; uint16_t reflectivity; uint16_t ring; uint16_t ambient;
# uint32_t range }, 48 bytes. Organised: height = pixels_per_column (beams), width =
# columns_per_frame (ouster-ros/src/point_cloud_processor.h).
OUSTER_LAYOUT = [('x', PointField.FLOAT32, 0), ('y', PointField.FLOAT32, 4),
                 ('z', PointField.FLOAT32, 8), ('intensity', PointField.FLOAT32, 16),
                 ('t', PointField.UINT32, 20), ('reflectivity', PointField.UINT16, 24),
                 ('ring', PointField.UINT16, 26), ('ambient', PointField.UINT16, 28),
                 ('range', PointField.UINT32, 32)]
OUSTER_POINT_STEP = 48


# ros-drivers/velodyne (ros2 humble-devel), velodyne_pointcloud/src/lib/pointcloudXYZIRT.cpp
# and organized_cloudXYZIRT.cpp: fields x y z intensity FLOAT32, ring UINT16, time FLOAT32,
# laid out by sensor_msgs' addPointField (each field right after the previous one, no
# alignment): time sits at the unaligned offset 18 and point_step is 22. The organised cloud
# has width = lasers, one row per firing, is_dense false and NaN x y z intensity for a return
# out of range; its buffer starts zero-filled (datacontainerbase.hpp, setup()), so a cell never
# written stays (0, 0, 0). The unorganised cloud (height 1) holds only returns in range.
VELODYNE_LAYOUT = [('x', PointField.FLOAT32, 0), ('y', PointField.FLOAT32, 4),
                   ('z', PointField.FLOAT32, 8), ('intensity', PointField.FLOAT32, 12),
                   ('ring', PointField.UINT16, 16), ('time', PointField.FLOAT32, 18)]
VELODYNE_POINT_STEP = 22


# Livox-SDK/livox_ros_driver2 (1.2.6), src/lddc.cpp InitPointcloud2MsgHeader and src/comm/comm.h
# LivoxPointXyzrtlt (#pragma pack(1)): x y z FLOAT32, intensity FLOAT32 (the reflectivity),
# tag UINT8, line UINT8, timestamp FLOAT64 at the unaligned offset 18; point_step 26, height 1,
# is_dense true. A shot with no return is published at (0, 0, 0) (livox_ros_driver2 issue #88:
# "points, which are published in the origin are actually measurements with no return").
LIVOX_LAYOUT = [('x', PointField.FLOAT32, 0), ('y', PointField.FLOAT32, 4),
                ('z', PointField.FLOAT32, 8), ('intensity', PointField.FLOAT32, 12),
                ('tag', PointField.UINT8, 16), ('line', PointField.UINT8, 17),
                ('timestamp', PointField.FLOAT64, 18)]
LIVOX_POINT_STEP = 26
