"""DBSCAN: the labels of open3d's cluster_dbscan, point for point."""

from koopman_nav.perception.dbscan import dbscan_labels, NOISE_LABEL
import numpy as np
import open3d as o3d
import pytest


def _open3d_labels(points, eps, min_points):
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.cluster_dbscan(eps, min_points))


@pytest.mark.parametrize('seed', range(40))
def test_labels_are_open3d_s_on_random_clouds(seed):
    rng = np.random.default_rng(seed)
    count = int(rng.integers(1, 300))
    points = rng.uniform(-3.0, 3.0, (count, 3)) * rng.uniform(0.2, 1.5)
    eps, min_points = float(rng.uniform(0.1, 1.0)), int(rng.integers(1, 8))
    np.testing.assert_array_equal(dbscan_labels(points, eps, min_points),
                                  _open3d_labels(points, eps, min_points))


def test_labels_are_open3d_s_on_dense_touching_surfaces():
    """
    Check that the labels are Open3D's on dense, touching surfaces.

    Dense returns (far more neighbours than the nearest edges seeding the components), spheres
    that touch through a thin bridge and isolated noise.
    """
    rng = np.random.default_rng(3)
    directions = rng.normal(size=(600, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    spheres = np.vstack([directions[:300] * 0.5, directions[300:] * 0.5 + [2.0, 0.0, 0.0]])
    bridge = np.column_stack([np.linspace(0.5, 1.5, 4), np.zeros(4), np.zeros(4)])
    noise = rng.uniform(5.0, 30.0, (20, 3))
    points = rng.permutation(np.vstack([spheres, bridge, noise]))
    for eps, min_points in ((0.7, 3), (0.34, 3), (0.2, 5)):
        labels = dbscan_labels(points, eps, min_points)
        np.testing.assert_array_equal(labels, _open3d_labels(points, eps, min_points))
    assert set(dbscan_labels(points, 0.7, 3)) == {NOISE_LABEL, 0}


def test_empty_and_too_few_points():
    assert dbscan_labels(np.zeros((0, 3)), 0.7, 3).shape == (0,)
    np.testing.assert_array_equal(dbscan_labels(np.zeros((2, 3)), 0.7, 3), [-1, -1])


def test_labels_are_open3d_s_on_the_paper_mission_s_scans():
    """Check the labels on what detect() clusters: scans above the ground, voxelised when many."""
    from pathlib import Path

    from koopman_nav.perception import PerceptionConfig, Pose
    from koopman_nav.perception.detect import _ground_plane
    from koopman_nav.sim import load_scenario, World

    config = PerceptionConfig()
    scenario = load_scenario(Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
                             / 'paper_three_movers.yaml')
    world = World(scenario, seed=3)
    for _ in range(6):
        for _ in range(40):
            world.step(np.array([1.0, 0.0, 0.0]), 0.01)
        scan = world.lidar_scan()
        pose = Pose(scan.position, scan.orientation)
        points = scan.points @ pose.rotation().T + pose.position
        plane = _ground_plane(points, pose.position, config)
        if plane is not None:
            points = points[points @ plane[:3] + plane[3] > config.ground_distance_threshold_m]
        for cloud in (points, np.asarray(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
                points)).voxel_down_sample(config.voxel_size_m).points)):
            np.testing.assert_array_equal(
                dbscan_labels(cloud, config.cluster_eps_m, config.cluster_min_neighbours),
                _open3d_labels(cloud, config.cluster_eps_m, config.cluster_min_neighbours))
