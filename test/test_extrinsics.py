"""The LiDAR mount (base_link -> lidar): the simulator casts from it, perception undoes it."""

import math
from pathlib import Path

from koopman_nav.extrinsics import SensorMount
from koopman_nav.perception import detect, Pose
from koopman_nav.sim import load_scenario, World
import numpy as np
import pytest

SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
MOUNT = SensorMount(translation_m=(0.1, 0.0, -0.05), rpy_deg=(0.0, 10.0, 0.0))


def test_the_mount_composes_with_the_base_pose():
    yaw = math.pi / 2  # the base faces north
    base_q = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    position, orientation = SensorMount((0.1, 0.0, 0.0), (0.0, 0.0, 90.0)).sensor_pose(
        [1.0, 2.0, 3.0], base_q)
    assert position == pytest.approx([1.0, 2.1, 3.0])  # 0.1 m forward is north
    # yaw 90 on a base at yaw 90: the sensor faces west
    assert orientation == pytest.approx([0.0, 0.0, 1.0, 0.0], abs=1e-9) or (
        orientation == pytest.approx([0.0, 0.0, -1.0, 0.0], abs=1e-9))
    assert np.allclose(SensorMount().sensor_pose([1, 2, 3], base_q)[1], base_q)
    with pytest.raises(ValueError, match='rpy_deg'):
        SensorMount(rpy_deg=(0.0, float('nan'), 0.0))


@pytest.mark.parametrize('name', ['head_on.yaml', 'single_circle.yaml'])
def test_detections_with_a_mounted_lidar_stay_on_the_truth(name):
    """
    Check that perception with the LiDAR mount puts the obstacle on its true centre.

    Mount 0.1 m forward, 10 degrees pitch: with the mount the obstacle is within 0.05 m of its
    true centre; ignoring the mount it is not. The movers are at the UAV's height, wholly inside
    the +-15 degree beams (a sphere the beams clip is off by its clipping, mount or not).
    """
    scenario = load_scenario(SCENARIOS / name)
    world = World(scenario, seed=1, lidar_mount=MOUNT)
    errors, naive_errors = [], []
    for _ in range(5):
        for _ in range(10):
            world.step(None, 0.02)
        scan = world.lidar_scan()
        truth = world.obstacles_truth()
        uav = world.uav_state()
        sensor = MOUNT.sensor_pose(uav.position, uav.orientation)
        assert np.allclose(sensor[0], scan.position) and np.allclose(
            np.abs(sensor[1]), np.abs(scan.orientation))
        found = detect(scan.points, Pose(*sensor), None)
        naive = detect(scan.points, Pose(uav.position, uav.orientation), None)
        for detections, sink in ((found, errors), (naive, naive_errors)):
            for centre in detections.centres:
                sink.append(np.min(np.linalg.norm(truth.centers - centre, axis=1)))
    assert len(errors) >= 5
    assert max(errors) < 0.05, errors
    assert max(naive_errors) > 0.1  # the mount matters
