"""The world core: LiDAR geometry, motion laws, the UAV velocity loop, clearance, determinism."""

from dataclasses import replace
import math
from pathlib import Path

from koopman_nav.sim import load_scenario, Scenario, UavModel, UavSimConfig, World
from koopman_nav.sim.lidar import rotation_matrix
from koopman_nav.sim.motion import make_motion, RANDOM_GRID_S
from koopman_nav.sim.world import surface_distances
import numpy as np
import pytest

SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
NOISE_BOUND = 6.0  # [sigma] a hit further than this from every surface is a geometry error


def _scenario(obstacles, lidar=None, start=(0.0, 0.0, 2.0), wind=None):
    data = {'name': 'probe', 'duration_s': 10.0, 'ts': 0.2,
            'uav': {'start': list(start), 'goal': [10, 0, 2], 'radius': 0.3,
                    'goal_tolerance_m': 0.3},
            'obstacles': obstacles}
    if lidar is not None:
        data['lidar'] = lidar
    if wind is not None:
        data['wind'] = wind
    return Scenario.from_dict(data)


def _static(position, shape='sphere', radius=0.5, height=None):
    obstacle = {'shape': shape, 'radius': radius,
                'motion': {'type': 'static', 'position': list(position)}}
    if height is not None:
        obstacle['height'] = height
    return obstacle


def _world_points(scan):
    return scan.position + scan.points @ rotation_matrix(scan.orientation).T


@pytest.mark.parametrize('name', ['paper_three_movers', 'cylinder', 'crowd_ten'])
def test_every_lidar_hit_lies_on_a_surface_within_the_noise(name):
    world = World(load_scenario(SCENARIOS / f'{name}.yaml'), seed=1)
    for _ in range(20):
        world.step([1.5, 0.3, 0.2], 0.2)  # accelerating: the sensor is tilted
    scan = world.lidar_scan()
    points = _world_points(scan)
    assert len(points) > 1000
    shapes = world._shapes
    distance = np.array([min(abs(p[2]), np.abs(surface_distances(p, shapes)).min())
                         for p in points])
    sigma = world.scenario.lidar.noise_std_m
    assert distance.max() < NOISE_BOUND * sigma
    assert np.linalg.norm(scan.points, axis=1).max() <= world.scenario.lidar.range_m + (
        NOISE_BOUND * sigma)
    obstacle_hits = np.sum(distance < np.abs(points[:, 2]) - NOISE_BOUND * sigma)
    assert obstacle_hits > 0  # not only ground


def _beam_range(world, azimuth_deg):
    """Range of the horizontal beam at ``azimuth_deg``; inf if it was dropped."""
    lidar = world.scenario.lidar
    directions = world.lidar.directions
    scan = world.lidar_scan()
    target = np.array([math.cos(math.radians(azimuth_deg)), math.sin(math.radians(azimuth_deg)),
                       0.0])
    unit = scan.points / np.linalg.norm(scan.points, axis=1, keepdims=True)
    match = np.flatnonzero(unit @ target > 1.0 - 1e-9)
    assert directions.shape[0] == lidar.channels * lidar.horizontal_samples
    return float(np.linalg.norm(scan.points[match[0]])) if match.size else math.inf


def test_a_ray_toward_a_known_obstacle_hits_it_at_the_right_range():
    lidar = {'channels': 3, 'horizontal_samples': 360, 'noise_std_m': 0.0}
    world = World(_scenario([_static([5.0, 0.0, 2.0]),
                             _static([0.0, 3.0, 0.0], 'cylinder', 0.4, 4.0)], lidar))
    assert _beam_range(world, 0.0) == pytest.approx(4.5, abs=1e-9)
    assert _beam_range(world, 90.0) == pytest.approx(2.6, abs=1e-9)
    assert _beam_range(world, 180.0) == math.inf  # nothing there, the horizontal beam misses


def test_out_of_range_returns_are_dropped_and_noise_has_the_configured_std():
    lidar = {'channels': 3, 'horizontal_samples': 3600, 'noise_std_m': 0.05, 'range_m': 4.0}
    # The sensor inside the cylinder: the loader rejects such a start, so it is put there
    # after loading.
    outside = _scenario([_static([0.0, 0.0, 0.0], 'cylinder', 3.0, 3.0)], lidar,
                        start=(5.0, 0.0, 1.0))
    inside = replace(outside, uav=replace(outside.uav, start=(0.0, 0.0, 1.0)))
    world = World(inside, seed=3)
    scan = world.lidar_scan()
    ranges = np.linalg.norm(scan.points, axis=1)
    horizontal = np.abs(scan.points[:, 2]) < 1e-6 * ranges
    # the horizontal beam hits the cylinder wall from inside at exactly 3 m
    assert np.std(ranges[horizontal] - 3.0) == pytest.approx(0.05, rel=0.1)
    far = World(_scenario([_static([20.0, 0.0, 2.0])], lidar)).lidar_scan()
    assert far.points.shape == (0, 3)  # the sphere and the ground (7.7 m) are beyond 4 m


def test_self_points_are_optional_and_close_to_the_sensor():
    lidar = {'channels': 2, 'horizontal_samples': 36, 'self_points': 7}
    scan = World(_scenario([], lidar, start=(0.0, 0.0, 50.0))).lidar_scan()
    assert scan.points.shape == (7, 3)  # 50 m up: only the airframe answers
    assert np.all(np.linalg.norm(scan.points, axis=1) < 0.5)


FAR_START = (-100.0, 0.0, 2.0)  # [m] a UAV start clear of every probe obstacle


def _law(motion, seed=0):
    spec = _scenario([{'shape': 'sphere', 'radius': 0.3, 'motion': motion}],
                     start=FAR_START).obstacles[0]
    return make_motion(spec.motion, np.random.default_rng(seed))


TIMES = np.linspace(0.0, 30.0, 301)


def test_a_circle_stays_on_its_circle_at_its_speed():
    law = _law({'type': 'circle', 'center': [1, 2, 3], 'radius': 2.0, 'speed': -0.8,
                'phase': 0.5})
    for t in TIMES:
        position, velocity = law.state(t)
        assert np.linalg.norm(position[:2] - [1, 2]) == pytest.approx(2.0)
        assert position[2] == 3.0 and np.linalg.norm(velocity) == pytest.approx(0.8)
        radial = position[:2] - [1, 2]
        assert radial[0] * velocity[1] - radial[1] * velocity[0] < 0  # clockwise, speed < 0
    assert law.state(0.0)[0][:2] == pytest.approx([1 + 2 * math.cos(0.5), 2 + 2 * math.sin(0.5)])


@pytest.mark.parametrize('motion', [
    {'type': 'figure8', 'center': [0, 0, 2], 'size': [1.5, 2.5], 'period': 12.0, 'phase': 0.3},
    {'type': 'linear', 'start': [0, 0, 2], 'velocity': [0.7, -0.4, 0.1],
     'bounds': [[-1, -2, 1], [3, 1, 3]]},
    {'type': 'waypoints', 'points': [[0, 0, 2], [4, 0, 2], [4, 3, 2]], 'speed': 0.9,
     'loop': True},
    {'type': 'random', 'start': [0, 0, 2], 'speed': 0.6, 'bounds': [[-2, -2, 2], [2, 2, 2]],
     'turn_rate_std': 0.8},
])
def test_velocities_match_the_positions_and_paths_stay_in_their_region(motion):
    law = _law(motion)
    states = [law.state(t) for t in TIMES]
    positions = np.array([s[0] for s in states])
    velocities = np.array([s[1] for s in states])
    step = TIMES[1] - TIMES[0]
    finite_difference = np.diff(positions, axis=0) / step
    mid = 0.5 * (velocities[1:] + velocities[:-1])
    agree = np.linalg.norm(finite_difference - mid, axis=1) < 0.05
    assert agree.mean() > 0.9  # away from the reflections and corners
    if motion['type'] == 'figure8':
        assert np.abs(positions[:, 0]).max() == pytest.approx(1.5, rel=1e-2)
        assert np.abs(positions[:, 1]).max() == pytest.approx(2.5, rel=1e-2)
        assert law.state(12.0)[0] == pytest.approx(law.state(0.0)[0])
    if 'bounds' in motion:
        low, high = np.array(motion['bounds'])
        assert np.all(positions >= low - 1e-9) and np.all(positions <= high + 1e-9)
    if motion['type'] in ('random', 'waypoints'):
        speeds = np.linalg.norm(velocities, axis=1)
        assert speeds.max() <= motion['speed'] * (1 + 1e-9)
        assert np.median(speeds) == pytest.approx(motion['speed'])


def test_the_random_walk_is_reproducible_and_step_size_independent():
    motion = {'type': 'random', 'start': [0, 0, 2], 'speed': 0.6,
              'bounds': [[-2, -2, 2], [2, 2, 2]], 'turn_rate_std': 0.8}
    coarse, fine = _law(motion, 4), _law(motion, 4)
    for t in np.arange(0.0, 10.0, RANDOM_GRID_S / 3):
        fine.state(t)
    assert coarse.state(10.0)[0] == pytest.approx(fine.state(10.0)[0])
    assert not np.allclose(_law(motion, 5).state(10.0)[0], coarse.state(10.0)[0])


def _ideal_loop():
    return UavSimConfig(command_latency_s=0.0, actuator_time_constant_s=0.0)


@pytest.mark.parametrize('axis, step, gain', [(0, 1.0, 1.8), (1, -1.5, 1.8), (2, 0.5, 4.0)])
def test_uav_reaches_a_velocity_step_with_the_configured_gain(axis, step, gain):
    uav = UavModel(_ideal_loop(), [0.0, 0.0, 5.0])
    reference = np.zeros(3)
    reference[axis] = step
    uav.command(reference)
    for t in np.arange(0.1, 3.0, 0.1):
        uav.advance(0.1)
        expected = step * (1.0 - math.exp(-gain * t))
        assert uav.velocity[axis] == pytest.approx(expected, abs=0.01 * abs(step))
    assert np.delete(uav.velocity, axis) == pytest.approx(0.0)


def test_uav_never_exceeds_its_limits_and_applies_the_latency():
    config = UavSimConfig()
    uav = UavModel(config, [0.0, 0.0, 5.0])
    tan_tilt = math.tan(math.radians(config.max_tilt_deg))
    history = []
    for reference in ([20.0, 20.0, 5.0], [-20.0, 0.0, -5.0], [0.0, 0.0, 0.0]):
        uav.command(reference)
        for _ in range(300):
            uav.advance(0.01)
            history.append((uav.acceleration.copy(), uav.velocity.copy()))
    accelerations = np.array([h[0] for h in history])
    velocities = np.array([h[1] for h in history])
    horizontal = np.linalg.norm(accelerations[:, :2], axis=1)
    assert horizontal.max() <= config.max_acceleration_xy_m_s2 + 1e-9
    assert np.all(horizontal <= (config.gravity_m_s2 + accelerations[:, 2]) * tan_tilt + 1e-9)
    assert accelerations[:, 2].max() <= config.max_acceleration_up_m_s2 + 1e-9
    assert accelerations[:, 2].min() >= -config.max_acceleration_down_m_s2 - 1e-9
    assert np.linalg.norm(velocities[:, :2], axis=1).max() <= config.max_velocity_xy_m_s + 1e-6
    assert velocities[:, 2].max() <= config.max_velocity_up_m_s + 1e-6
    assert horizontal.max() == pytest.approx(config.max_acceleration_xy_m_s2, rel=1e-3)

    late = UavModel(config, [0.0, 0.0, 5.0])
    late.command([1.0, 0.0, 0.0])
    late.advance(config.command_latency_s - 0.01)
    assert np.all(late.velocity == 0.0)
    late.advance(0.05)
    assert late.velocity[0] > 0.0


def test_a_lost_command_holds_position_and_wind_pushes():
    uav = UavModel(UavSimConfig(), [0.0, 0.0, 3.0])
    uav.command([2.0, 0.0, 0.0])
    uav.advance(2.0)
    uav.command(None)
    uav.advance(15.0)
    held = uav.position.copy()
    uav.advance(5.0)
    assert np.linalg.norm(uav.position - held) < 0.05 and np.linalg.norm(uav.velocity) < 0.05
    windy = World(_scenario([], wind={'mean': [2.0, 0.0, 0.0], 'gust_std': 0.0}))
    for _ in range(50):
        windy.step([0.0, 0.0, 0.0], 0.2)
    assert windy.uav_state().velocity[0] > 0.1  # a loop without integrator drifts downwind


def test_clearance_and_collisions():
    world = World(_scenario([_static([3.0, 0.0, 2.0]),
                             _static([0.0, 2.0, 0.0], 'cylinder', 0.5, 1.0)]))
    assert world.clearance() == pytest.approx([3.0 - 0.5 - 0.3, math.hypot(1.5, 1.0) - 0.3])
    truth = world.obstacles_truth()
    assert truth.centers == pytest.approx(np.array([[3.0, 0.0, 2.0], [0.0, 2.0, 0.5]]))
    assert truth.radii == pytest.approx([0.5, 0.5]) and truth.velocities == pytest.approx(0.0)
    for _ in range(40):
        world.step([1.0, 0.0, 0.0], 0.1)
    assert world.collision_steps > 0 and world.min_clearance_m < 0.0
    assert world.ground_collision_steps == 0 and world.min_ground_clearance_m > 1.0
    assert world.min_obstacle_clearance_m == world.min_clearance_m


def test_ground_contact_is_a_collision():
    """
    Check that ground contact is a collision.

    The UAV sphere below the ground (centre z < radius) is a collision step, counted with the
    obstacle collisions; clearance() stays the obstacles'.
    """
    low = World(_scenario([_static([8.0, 0.0, 2.0])], start=(0.0, 0.0, 0.4)))
    assert low.ground_clearance() == pytest.approx(0.4 - 0.3)
    for _ in range(10):
        low.step([0.0, 0.0, 0.0], 0.2)  # hovering 0.1 m above the ground: no contact
    assert low.collision_steps == low.ground_collision_steps == 0
    assert low.min_ground_clearance_m == pytest.approx(0.1, abs=0.01)
    assert low.min_clearance_m == pytest.approx(0.1, abs=0.01)  # nearer than the obstacle
    assert low.min_obstacle_clearance_m == pytest.approx(math.hypot(8.0, 1.6) - 0.5 - 0.3,
                                                         abs=0.01)
    assert low.mission().outcome == 'flying'

    world = World(_scenario([], start=(0.0, 0.0, 1.0)))
    status = world.mission()
    assert status.clearance_m == pytest.approx(0.7) and status.collisions == 0
    for _ in range(15):
        world.step([0.0, 0.0, -1.0], 0.2)  # down into the ground, where the simulator stops it
    assert world.uav_state().position[2] == 0.0
    assert world.clearance().shape == (0,)
    assert world.ground_clearance() == pytest.approx(-0.3)
    assert world.collision_steps == world.ground_collision_steps > 0
    assert world.min_ground_clearance_m == world.min_clearance_m == pytest.approx(-0.3)
    assert math.isinf(world.min_obstacle_clearance_m)
    status = world.mission()
    assert status.outcome == 'collision' and status.collisions == world.collision_steps
    assert status.clearance_m == pytest.approx(-0.3) and status.min_clearance_m < 0.0


def test_the_world_is_deterministic_per_scenario_and_seed():
    scenario = load_scenario(SCENARIOS / 'crowd_ten.yaml')

    def run(seed):
        world = World(scenario, seed=seed)
        for k in range(25):
            world.step([1.0, 0.2 * math.sin(k), 0.0], 0.2)
        return world.lidar_scan(), world.uav_state(), world.obstacles_truth()

    first, again, other = run(11), run(11), run(12)
    assert np.array_equal(first[0].points, again[0].points)
    assert np.array_equal(first[1].position, again[1].position)
    assert np.array_equal(first[2].centers, again[2].centers)
    assert first[0].points.shape != other[0].points.shape or not np.array_equal(
        first[0].points, other[0].points)
    assert not np.array_equal(first[2].centers, other[2].centers)  # the random walkers
