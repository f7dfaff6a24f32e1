"""The plan carries the half-spaces its QP used, and the koopman_mpc node draws those."""

from types import SimpleNamespace

from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction
from koopman_nav.mpc.condensed import Condenser
from koopman_nav.mpc.model import rollout
import numpy as np
import pytest

H = 15
TS = 0.2


def _crossing_obstacles(rng, count=3):
    """Obstacles crossing the UAV's path, with per-step uncertainty margins."""
    steps = np.arange(H + 1)[:, None] * TS
    obstacles = []
    for index in range(count):
        start = np.array([3.0 + 2.0 * index, -2.0 + index, 2.0]) + rng.normal(0.0, 0.2, 3)
        velocity = np.array([-0.3, 0.8 - 0.4 * index, 0.0])
        uncertainty = 0.05 * np.arange(H + 1) * (index + 1)
        obstacles.append(ObstaclePrediction(start + steps * velocity, 0.4 + 0.1 * index,
                                            uncertainty_m=uncertainty))
    return obstacles


def _plan_and_qp(monkeypatch, config, obstacles):
    """Plan once and return the plan and the condensed QP the DAQP backend solved."""
    built = []
    original = Condenser.build
    monkeypatch.setattr(Condenser, 'build',
                        lambda self, data: built.append((self, original(self, data)))
                        or built[-1][1])
    planner = MpcPlanner(config)
    state = np.array([0.0, 0.0, 2.0, 1.0, 0.2, 0.0])
    plan = planner.plan(state, np.array([20.0, 0.0, 2.0]), obstacles,
                        previous_command=np.array([1.2, 0.0, 0.0]))
    assert built, 'the DAQP backend built no QP'
    condenser, qp = built[-1]
    return planner, plan, condenser, qp


@pytest.mark.parametrize('latency_s', [0.0, 0.05])
def test_the_carried_half_spaces_are_the_qp_constraint_rows(monkeypatch, latency_s):
    rng = np.random.default_rng(4)
    # latency_s 0: no lead at all (the actuator lag's equivalent delay is a lead too).
    config = MpcConfig(horizon_steps=H, ts=TS, backend='daqp', command_latency_s=latency_s,
                       actuator_time_constant_s=0.05 if latency_s else 0.0)
    obstacles = _crossing_obstacles(rng)
    planner, plan, condenser, qp = _plan_and_qp(monkeypatch, config, obstacles)
    count = plan.half_space_normals.shape[0]
    assert count == len(obstacles) and plan.half_space_obstacles.tolist() == [0, 1, 2]
    rows = qp.g_matrix[qp.obstacle_rows].reshape(count, H, -1)
    lower = qp.g_lower[qp.obstacle_rows].reshape(count, H)
    n_u = condenser.n_inputs
    start = plan.states[0]  # the state the QP started from (after the latency)
    # Each obstacle row, for any inputs u, reads eta^T p_mu(u) - offset (plus the slack): the
    # carried normal and offset, at the positions the dynamics give.
    for _ in range(3):
        inputs = rng.uniform(-2.0, 2.0, (H, 3))
        positions = rollout(planner.a_matrix, planner.b_matrix, start, inputs)[:, :3]
        row_values = rows[:, :, :n_u] @ inputs.ravel() - lower
        carried = (np.einsum('kmi,mi->km', plan.half_space_normals[:, 1:], positions[1:])
                   - plan.half_space_offsets_m[:, 1:])
        np.testing.assert_allclose(row_values, carried, atol=1e-9)
    # The points lie on their planes, at the kept distance (uncertainty included) from the
    # interpolated centres.
    on_plane = (np.einsum('kmi,kmi->km', plan.half_space_normals, plan.half_space_points_m)
                - plan.half_space_offsets_m)
    np.testing.assert_allclose(on_plane, 0.0, atol=1e-9)
    if latency_s == 0.0:
        for k, obstacle in enumerate(obstacles):
            kept = (config.uav_radius_m + obstacle.radius + config.safety_margin_m
                    + obstacle.uncertainty_m)
            np.testing.assert_allclose(
                np.linalg.norm(plan.half_space_points_m[k] - obstacle.positions, axis=1), kept)


def test_dropped_obstacles_are_not_carried(monkeypatch):
    rng = np.random.default_rng(5)
    config = MpcConfig(horizon_steps=H, ts=TS, max_obstacles=2)
    obstacles = _crossing_obstacles(rng)
    _, plan, _, qp = _plan_and_qp(monkeypatch, config, obstacles)
    assert plan.obstacles_dropped == 1
    assert plan.half_space_points_m.shape == (2, H + 1, 3)
    assert qp.g_matrix[qp.obstacle_rows].shape[0] == 2 * H


def test_the_node_markers_draw_the_carried_half_spaces():
    pytest.importorskip('rclpy')
    from koopman_nav import ros_conversions as conv

    rng = np.random.default_rng(6)
    normals = rng.normal(size=(2, H + 1, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    points = rng.normal(size=(2, H + 1, 3))  # nothing a recomputation could produce
    plan = SimpleNamespace(half_space_normals=normals, half_space_points_m=points)
    predictions = [SimpleNamespace(positions=rng.normal(size=(H + 1, 3)),
                                   prediction_radius_m=None) for _ in range(3)]
    output = SimpleNamespace(plan=plan, predictions=predictions)
    markers = conv.control_output_to_markers(output, 'map', 1.0).markers
    planes = [m for m in markers if m.ns == 'constraints']
    assert len([m for m in markers if m.ns == 'predictions']) == 3
    assert len(planes) == 2
    for plane, point, normal in zip(planes, points[:, 1], normals[:, 1]):
        position = [plane.pose.position.x, plane.pose.position.y, plane.pose.position.z]
        np.testing.assert_allclose(position, point)
        x, y, z, w = (plane.pose.orientation.x, plane.pose.orientation.y,
                      plane.pose.orientation.z, plane.pose.orientation.w)
        local_z = [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]
        np.testing.assert_allclose(local_z, normal, atol=1e-9)
    empty = SimpleNamespace(plan=SimpleNamespace(half_space_normals=np.zeros((0, 0, 3)),
                                                 half_space_points_m=np.zeros((0, 0, 3))),
                            predictions=[])
    assert [m.ns for m in conv.control_output_to_markers(empty, 'map', 1.0).markers] == ['']
