"""The odometry buffer perception_module and obstacle_tracker look a cloud's pose up in."""

from koopman_nav.nodes.common import PoseBuffer
from koopman_nav.nodes.qos import POSE_BUFFER, POSE_QOS


def test_the_pose_nearest_the_stamp_within_the_age_bound_is_found():
    poses = PoseBuffer(max_age_s=0.1)
    assert poses.at(1.0) is None and poses.last_stamp_s is None and len(poses) == 0
    for stamp_s in (1.00, 1.02, 1.04):
        poses.append((stamp_s, f'pose at {stamp_s:.2f}'))
    assert poses.at(1.02) == 'pose at 1.02'
    assert poses.at(1.011) == 'pose at 1.02'
    assert poses.at(1.009) == 'pose at 1.00'
    assert poses.at(1.14) == 'pose at 1.04'  # 0.1 s away: still close enough
    assert poses.at(0.95) == 'pose at 1.00'


def test_a_tie_goes_to_the_pose_added_first():
    poses = PoseBuffer(max_age_s=0.25)
    poses.append((1.0, 'first'))
    poses.append((1.5, 'second'))
    assert poses.at(1.25) == 'first'


def test_stamps_out_of_order_are_looked_up_all_the_same():
    poses = PoseBuffer(max_age_s=0.05)
    for stamp_s in (2.0, 1.0, 3.0, 1.5):
        poses.append((stamp_s, stamp_s))
    assert [poses.at(s) for s in (1.01, 1.49, 2.02, 2.97)] == [1.0, 1.5, 2.0, 3.0]
    assert poses.last_stamp_s == 1.5  # the pose added last, not the newest stamp


def test_a_stale_or_future_stamp_finds_no_pose():
    poses = PoseBuffer(max_age_s=0.1)
    poses.append((5.0, 'pose'))
    assert poses.at(4.85) is None
    assert poses.at(5.2) is None
    assert poses.at(5.0) == 'pose'


def test_a_full_buffer_forgets_the_pose_added_first():
    poses = PoseBuffer(max_age_s=10.0, capacity=3)
    for stamp_s in (1.0, 2.0, 3.0, 4.0):
        poses.append((stamp_s, stamp_s))
    assert len(poses) == 3
    assert poses.at(1.0) == 2.0  # 1.0 went: the nearest left is 2.0
    assert poses.last_stamp_s == 4.0


def test_the_default_capacity_is_the_depth_of_the_odometry_subscription():
    poses = PoseBuffer(max_age_s=1.0)
    for k in range(POSE_BUFFER + 50):
        poses.append((0.02 * k, k))
    assert len(poses) == POSE_BUFFER == POSE_QOS.depth
    assert poses.at(0.0) == 50  # the first 50 went
