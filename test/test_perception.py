"""detect() on simulator scans: obstacles found, ground and self points dropped, bad clouds."""

from __future__ import annotations

from pathlib import Path

from koopman_nav.perception import (detect, FIT_CENTROID, fit_circle_xy, fit_sphere,
                                    PerceptionConfig, Pose)
from koopman_nav.perception.detect import _clusters, _ground_plane
from koopman_nav.perception.sphere_fit import (fit_circles_xy, fit_spheres, GAUSS_NEWTON_STEPS,
                                               MAX_CONDITION, MIN_CIRCLE_POINTS,
                                               MIN_SPHERE_POINTS, SphereFit)
from koopman_nav.sim import load_scenario, World
import numpy as np
import pytest

SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
CENTRE_BOUND_M = 0.5  # [m] every in-view obstacle is detected within this of its true centre
MEAN_SPHERE_FIT_BOUND_M = 0.25  # [m] mean centre error of the default (sphere fit) estimator
MIN_VIEW_POINTS = 5  # [-] returns an obstacle needs to count as in view (min_cluster_points)


def _scans(name, count, seed=1, self_points=0, steps_between=20, velocity=(0.5, 0.0, 0.0)):
    scenario = load_scenario(SCENARIOS / f'{name}.yaml')
    if self_points:
        from dataclasses import replace
        scenario = replace(scenario, lidar=replace(scenario.lidar, self_points=self_points))
    world = World(scenario, seed=seed)
    for _ in range(count):
        for _ in range(steps_between):
            world.step(np.array(velocity), 0.01)
        yield world.lidar_scan(), world.obstacles_truth()


def _in_view(scan, truth):
    """Return the indices of obstacles hit by at least MIN_VIEW_POINTS returns (map frame)."""
    pose = Pose(scan.position, scan.orientation)
    points = scan.points @ pose.rotation().T + pose.position
    distance = np.linalg.norm(points[:, None, :] - truth.centers[None], axis=2)
    reach = np.maximum(truth.radii, truth.heights / 2.0) + 0.05
    counts = (distance <= reach[None]).sum(axis=0)
    return np.flatnonzero(counts >= MIN_VIEW_POINTS)


def _errors(name, estimator, count=15):
    config = PerceptionConfig(centre_estimator=estimator)
    errors = []
    for scan, truth in _scans(name, count):
        found = detect(scan.points, Pose(scan.position, scan.orientation), config)
        for index in _in_view(scan, truth):
            offsets = np.linalg.norm(found.centres - truth.centers[index], axis=1)
            assert offsets.size and offsets.min() < CENTRE_BOUND_M, (name, index, offsets)
            errors.append(offsets.min())
    return np.array(errors)


def test_every_obstacle_in_view_is_found_in_the_three_mover_scene():
    errors = _errors('paper_three_movers', 'sphere_fit')
    assert errors.size >= 30
    assert errors.mean() < MEAN_SPHERE_FIT_BOUND_M


def test_sphere_fit_beats_the_centroid_and_is_the_default():
    assert PerceptionConfig().centre_estimator == 'sphere_fit'
    fitted = _errors('paper_three_movers', 'sphere_fit', count=8)
    centroid = _errors('paper_three_movers', 'centroid', count=8)
    assert fitted.mean() < centroid.mean()


def test_the_cylinder_scene_is_detected():
    errors = _errors('cylinder', 'sphere_fit', count=8)
    assert errors.size >= 8


def test_ground_and_self_points_never_become_clusters():
    for scan, truth in _scans('paper_three_movers', 5, self_points=200):
        found = detect(scan.points, Pose(scan.position, scan.orientation))
        assert found.stats.self_points == 200
        assert found.stats.ground_plane is not None
        assert found.stats.ground_plane[2] == pytest.approx(1.0, abs=1e-3)
        assert found.stats.ground_points > 1000
        near = np.min(np.linalg.norm(found.centres[:, None] - truth.centers[None], axis=2),
                      axis=1)
        assert np.all(near < CENTRE_BOUND_M)  # no cluster away from an obstacle


def test_empty_nan_and_ground_only_clouds_give_no_detections(rng):
    pose = Pose(np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    assert len(detect(np.zeros((0, 3)), pose)) == 0
    nan = np.full((500, 3), np.nan)
    found = detect(nan, pose)
    assert len(found) == 0 and found.stats.nonfinite_points == 500
    ground = np.column_stack([rng.uniform(-10, 10, (3000, 2)), np.full(3000, -2.0)])
    ground[::7] = np.inf
    assert len(detect(ground, pose)) == 0


def test_no_ground_in_view_keeps_the_obstacle(rng):
    pose = Pose(np.array([0.0, 0.0, 10.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    direction = rng.normal(size=(400, 3))
    direction[:, 0] = -np.abs(direction[:, 0])
    sphere = 0.5 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
    found = detect(sphere + [5.0, 0.0, 0.0], pose)
    assert len(found) == 1 and found.stats.ground_plane is None
    np.testing.assert_allclose(found.centres[0], [5.0, 0.0, 10.0], atol=0.02)


def test_slanted_floor_is_dropped(rng):
    tilt = np.radians(10.0)
    pose = Pose(np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0]))
    xy = rng.uniform(-10, 10, (4000, 2))
    floor = np.column_stack([xy, -2.0 + np.tan(tilt) * xy[:, 0]])
    found = detect(floor, pose)
    assert len(found) == 0 and found.stats.ground_plane is not None


def test_a_rotated_sensor_is_transformed_to_map():
    half = np.radians(90.0) / 2.0  # yaw 90 deg: sensor x is map y
    pose = Pose(np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, np.sin(half), np.cos(half)]))
    angle = np.linspace(-1.2, 1.2, 60)
    ring = np.column_stack([4.0 - 0.5 * np.cos(angle), 0.5 * np.sin(angle), np.zeros(60)])
    found = detect(ring, pose, PerceptionConfig(centre_estimator='centroid'))
    assert len(found) == 1 and found.fit_kinds[0] == FIT_CENTROID
    assert found.centres[0][1] > 5.0 and abs(found.centres[0][0] - 1.0) < 0.6


def test_sphere_and_circle_fits_recover_known_shapes(rng):
    direction = rng.normal(size=(300, 3))
    cap = direction[direction[:, 0] < 0.0]
    cap = 0.7 * cap / np.linalg.norm(cap, axis=1, keepdims=True) + [3.0, 1.0, 2.0]
    sphere = fit_sphere(cap + rng.normal(scale=0.005, size=cap.shape))
    np.testing.assert_allclose(sphere.centre, [3.0, 1.0, 2.0], atol=0.02)
    assert sphere.radius == pytest.approx(0.7, abs=0.02)
    angle = rng.uniform(-1.0, 1.0, 100)
    wall = np.column_stack([0.3 * np.cos(angle), 0.3 * np.sin(angle), rng.uniform(0, 2, 100)])
    circle = fit_circle_xy(wall)
    np.testing.assert_allclose(circle.centre, [0.0, 0.0], atol=1e-9)
    assert fit_sphere(np.zeros((3, 3))) is None


def test_malformed_points_and_config_raise():
    pose = Pose(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
    with pytest.raises(ValueError, match='shape'):
        detect(np.zeros((4, 2)), pose)
    with pytest.raises(ValueError, match='quaternion'):
        Pose(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match='centre_estimator'):
        PerceptionConfig(centre_estimator='mean')
    with pytest.raises(ValueError, match='unknown'):
        PerceptionConfig.from_parameters({'perception.nope': 1})
    assert PerceptionConfig.from_parameters({'perception.voxel_size_m': 0.2}).voxel_size_m == 0.2


def _ouster_like(points, rng, height=16, placeholder=np.nan):
    """
    Pack the scan's points in an organised ouster-ros cloud.

    The os_point.h layout (see lidar_layouts.py), the points in order, between no-return cells
    holding ``placeholder``.
    """
    from lidar_layouts import driver_cloud, OUSTER_LAYOUT, OUSTER_POINT_STEP

    width = -(-len(points) * 5 // 4 // height)  # about one cell in five has no return
    cells = np.full((height * width, 3), placeholder, dtype=np.float32)
    hit = np.sort(rng.choice(height * width, size=len(points), replace=False))
    cells[hit] = points
    values = {name: cells[:, axis] for axis, name in enumerate('xyz')}
    values['ring'] = np.repeat(np.arange(height), width)
    return driver_cloud(OUSTER_LAYOUT, OUSTER_POINT_STEP, values, height, width)


def _livox_like(points, rng):
    """Pack the scan's points in a livox_ros_driver2 cloud (height 1) with (0, 0, 0) no-returns."""
    from lidar_layouts import driver_cloud, LIVOX_LAYOUT, LIVOX_POINT_STEP

    cells = np.zeros((len(points) + len(points) // 10, 3), dtype=np.float32)
    hit = np.sort(rng.choice(len(cells), size=len(points), replace=False))
    cells[hit] = points
    values = {name: cells[:, axis] for axis, name in enumerate('xyz')}
    values['timestamp'] = np.arange(len(cells)) * 1e4
    return driver_cloud(LIVOX_LAYOUT, LIVOX_POINT_STEP, values, 1, len(cells), is_dense=True)


def _float64_big_endian(points):
    """Pack the scan's points as big-endian FLOAT64 x y z with a padded organised layout."""
    from lidar_layouts import driver_cloud
    from sensor_msgs.msg import PointField

    layout = [(name, PointField.FLOAT64, 8 * axis) for axis, name in enumerate('xyz')]
    height = 4
    cells = np.full((height * (len(points) // height + 2), 3), np.nan)  # NaN cells at the end
    cells[:len(points)] = points
    values = {name: cells[:, axis] for axis, name in enumerate('xyz')}
    return driver_cloud(layout, 32, values, height, len(cells) // height, row_padding=6,
                        bigendian=True)


@pytest.mark.parametrize('layout', ['ouster_nan', 'ouster_zero', 'livox', 'float64_be'])
def test_driver_layouts_give_the_detections_of_the_plain_cloud(rng, layout):
    """
    Check that driver layouts give the detections of the plain cloud.

    A simulator scan packed as a driver publishes it (no-return cells between the returns) and
    read with cloud_to_points, as perception_node does, gives the same detections as the plain
    cloud, each in-view obstacle found near its true centre.
    """
    from koopman_nav import ros_conversions as conv

    checked = 0
    for scan, truth in _scans('paper_three_movers', 3):
        points = scan.points.astype(np.float32)
        msg = {'ouster_nan': lambda: _ouster_like(points, rng),
               'ouster_zero': lambda: _ouster_like(points, rng, placeholder=0.0),
               'livox': lambda: _livox_like(points, rng),
               'float64_be': lambda: _float64_big_endian(points)}[layout]()
        assert conv.cloud_to_array(msg).shape[0] > len(points)
        read = conv.cloud_to_points(msg)
        np.testing.assert_array_equal(read, points)
        pose = Pose(scan.position, scan.orientation)
        found, plain = detect(read, pose), detect(points, pose)
        assert found.stats.nonfinite_points == 0 and found.stats.input_points == len(points)
        np.testing.assert_array_equal(found.centres, plain.centres)
        np.testing.assert_array_equal(found.radii, plain.radii)
        for index in _in_view(scan, truth):
            assert np.linalg.norm(found.centres - truth.centers[index], axis=1).min() < (
                CENTRE_BOUND_M)
            checked += 1
    assert checked >= 3


def _reference_fit(points, min_points):
    """Fit one cluster as the sphere fit did before the clusters were fitted together."""
    if points.shape[0] < min_points:
        return None
    dim = points.shape[1]
    mean = points.mean(axis=0)
    local = points - mean
    design = np.column_stack([2.0 * local, np.ones(local.shape[0])])
    target = np.einsum('ij,ij->i', local, local)
    solution, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
    if rank < dim + 1:
        return None
    centre = solution[:dim]
    radius_sq = solution[dim] + centre @ centre
    if not np.isfinite(radius_sq) or radius_sq <= 0.0:
        return None
    radius = float(np.sqrt(radius_sq))
    condition = np.inf
    for _ in range(GAUSS_NEWTON_STEPS):
        offsets = local - centre
        distances = np.linalg.norm(offsets, axis=1)
        if np.any(distances == 0.0):
            return None
        jacobian = np.column_stack([-offsets / distances[:, None], -np.ones(local.shape[0])])
        normal = jacobian.T @ jacobian
        condition = float(np.linalg.cond(normal))
        if not np.isfinite(condition) or condition > MAX_CONDITION:
            return SphereFit(centre + mean, radius, np.inf, condition)
        step = np.linalg.solve(normal, jacobian.T @ (radius - distances))
        centre = centre + step[:dim]
        radius = radius + float(step[dim])
    residual = np.linalg.norm(local - centre, axis=1) - radius
    if not np.isfinite(radius) or radius <= 0.0:
        return None
    return SphereFit(centre + mean, radius, float(np.sqrt(np.mean(residual ** 2))), condition)


def _same_fit(one, other):
    if one is None or other is None:
        return one is None and other is None
    return bool(np.array_equal(one.centre, other.centre) and one.radius == other.radius
                and one.rms_m == other.rms_m and one.condition == other.condition)


def test_clusters_fitted_together_are_the_per_cluster_fits_to_the_bit(rng):
    config = PerceptionConfig()
    batches = [[rng.normal(size=(count, 3)) for count in (1, 3, 4, 5, 9, 40)],
               [np.zeros((6, 3)), rng.normal(size=(12, 3))],  # degenerate next to a fit
               [np.column_stack([np.arange(6.0), np.zeros(6), np.zeros(6)])]]  # collinear
    for scan, _ in _scans('paper_three_movers', 8):
        pose = Pose(scan.position, scan.orientation)
        points = scan.points @ pose.rotation().T + pose.position
        plane = _ground_plane(points, pose.position, config)
        if plane is not None:
            points = points[points @ plane[:3] + plane[3] > config.ground_distance_threshold_m]
        batches.append(_clusters(points, config)[0])
    assert sum(map(len, batches)) > 20
    for clusters in batches:
        for fitted, reference in ((fit_spheres(clusters), MIN_SPHERE_POINTS),
                                  (fit_circles_xy(clusters), MIN_CIRCLE_POINTS)):
            dim = 3 if reference == MIN_SPHERE_POINTS else 2
            for cluster, fit in zip(clusters, fitted, strict=True):
                expected = _reference_fit(np.ascontiguousarray(cluster[:, :dim]), reference)
                assert _same_fit(fit, expected), (fit, expected)
