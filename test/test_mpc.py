"""Tests of the convex MPC planner (koopman_nav.mpc): model, polytope, backends, fallback."""

from __future__ import annotations

from dataclasses import fields, replace

from koopman_nav.mpc import (discretize, DODECAHEDRON_NORMALS, MpcConfig, MpcPlanner,
                             ObstaclePrediction, qp_cost, select_normals, velocity_envelope)
from koopman_nav.mpc.cvxpy_backend import CvxpyBackend
from koopman_nav.mpc.osqp_backend import OsqpBackend
import numpy as np
import pytest

# The backends checked against the CVXPY oracle.
FAST_BACKENDS = ('osqp', 'daqp')

H = 15
# Generous time budget for the tests: they must not depend on the machine's load.
TEST_TIME_LIMIT_S = 10.0
TOLERANCE = 1e-3


# The tests fly the planner's own discrete model, so there is no latency or lag to compensate
# unless a test asks for it; the paper's K_vel 1.8 on every axis (the vehicle's 4.0 vertical
# gain, the default, is tested in test_mpc_model.py).
EXACT_MODEL = {'command_latency_s': 0.0, 'actuator_time_constant_s': 0.0,
               'velocity_gain_per_s': (1.8, 1.8, 1.8)}


def config(**options) -> MpcConfig:
    return MpcConfig(**{'time_limit_s': TEST_TIME_LIMIT_S, **EXACT_MODEL, **options})


def crossing_instance(rng, obstacles=3, horizon=H, ts=0.2):
    """Draw a UAV flying towards a goal 6-15 m away with obstacles crossing near its route."""
    position = np.array([0.0, 0.0, 1.5]) + rng.normal(0.0, 0.5, 3)
    velocity = rng.uniform(-1.0, 1.0, 3) * np.array([2.0, 2.0, 1.0])
    heading = rng.uniform(0.0, 2.0 * np.pi)
    distance = rng.uniform(6.0, 15.0)
    goal = position + distance * np.array([np.cos(heading), np.sin(heading), 0.0])
    goal[2] += rng.uniform(-0.5, 0.5)
    times = np.arange(horizon + 1)[:, None] * ts
    predictions = []
    for _ in range(obstacles):
        along = rng.uniform(0.2, 0.7) * distance
        centre = position + (goal - position) * along / distance + rng.normal(0.0, 0.7, 3) * [
            1.0, 1.0, 0.3]
        speed = rng.uniform(0.3, 1.5)
        angle = rng.uniform(0.0, 2.0 * np.pi)
        obstacle_velocity = speed * np.array([np.cos(angle), np.sin(angle), 0.0])
        start = centre - obstacle_velocity * rng.uniform(0.5, 2.0)
        predictions.append(ObstaclePrediction(start + obstacle_velocity * times,
                                              rng.uniform(0.2, 0.6)))
    return np.concatenate([position, velocity]), goal, predictions


# --- configuration ------------------------------------------------------------------------

def test_default_config_is_valid_and_documented_defaults_hold():
    cfg = MpcConfig()
    assert cfg.horizon_steps == 15 and cfg.ts == 0.2 and cfg.backend == 'daqp'
    assert cfg.max_obstacles == 10 and cfg.polytope == 'dodecahedron'
    assert cfg.horizon_s == pytest.approx(3.0)
    assert cfg.altitude_floor and cfg.min_altitude_m == 0.5 > cfg.uav_radius_m
    assert all(isinstance(getattr(cfg, f.name), tuple) for f in fields(cfg)
               if f.name.endswith(('_per_s', '_m_s', '_m_s2', '_weight')) and
               f.name not in ('terminal_weight', 'slack_weight', 'slack_quadratic_weight'))


@pytest.mark.parametrize('field, value, message', [
    ('horizon_steps', 0, 'horizon_steps: expected an integer in 1..'),
    ('horizon_steps', 2.5, 'horizon_steps: expected an integer'),
    ('backend', 'gurobi', 'backend: expected one of'),
    ('polytope', 'cube', 'polytope: expected one of'),
    ('max_velocity_m_s', (1.0, 1.0), 'max_velocity_m_s: expected 3 numbers'),
    ('max_acceleration_m_s2', (1.0, -1.0, 1.0), 'max_acceleration_m_s2: expected a positive'),
    ('slack_weight', float('nan'), 'slack_weight: expected a positive finite'),
    ('safety_margin_m', -0.1, 'safety_margin_m: expected a finite number >= 0'),
    ('polishing', 1, 'polishing: expected true or false'),
    ('max_obstacles', -1, 'max_obstacles: expected an integer in 0..'),
    ('min_altitude_m', float('inf'), 'min_altitude_m: expected a finite number'),
    ('min_altitude_m', 'ground', 'min_altitude_m: expected a number'),
    ('altitude_floor', 1, 'altitude_floor: expected true or false'),
])
def test_bad_config_values_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message):
        MpcConfig(**{field: value})


def test_from_parameters_converts_lists_and_rejects_unknown_names():
    cfg = MpcConfig.from_parameters({'mpc.max_velocity_m_s': [3.0, 3.0, 1.5],
                                     'mpc.horizon_steps': 20, 'other.x': 1})
    assert cfg.max_velocity_m_s == (3.0, 3.0, 1.5) and cfg.horizon_steps == 20
    with pytest.raises(ValueError, match=r"unknown MPC parameter\(s\) \['horizon'\]"):
        MpcConfig.from_parameters({'mpc.horizon': 20})


# --- model --------------------------------------------------------------------------------

def test_discretisation_is_the_exact_zero_order_hold():
    gain, ts = np.array([1.8, 1.2, 2.5]), 0.2
    a_matrix, b_matrix = discretize(gain, ts)
    decay = np.exp(-gain * ts)
    np.testing.assert_allclose(np.diag(a_matrix[3:, 3:]), decay, rtol=1e-12)
    np.testing.assert_allclose(np.diag(a_matrix[:3, 3:]), (1.0 - decay) / gain, rtol=1e-12)
    np.testing.assert_allclose(np.diag(b_matrix[3:]), 1.0 - decay, rtol=1e-12)
    np.testing.assert_allclose(np.diag(b_matrix[:3]), ts - (1.0 - decay) / gain, rtol=1e-12)
    np.testing.assert_array_equal(a_matrix[:3, :3], np.eye(3))
    # Fine Euler integration of the continuous model agrees.
    state, command, substeps = np.array([1.0, -2.0, 0.5, 0.3, -1.0, 0.2]), np.array(
        [2.0, 1.0, -0.5]), 20000
    x = state.copy()
    for _ in range(substeps):
        x = x + ts / substeps * np.concatenate([x[3:], gain * (command - x[3:])])
    np.testing.assert_allclose(a_matrix @ state + b_matrix @ command, x, atol=1e-4)


def test_velocity_envelope_is_the_bound_when_not_too_fast_and_brakes_otherwise():
    cfg = MpcConfig()
    bounds, accelerations = velocity_envelope(np.array([1.0, -2.0, 0.5]), cfg)
    np.testing.assert_allclose(bounds, np.broadcast_to(cfg.max_velocity_m_s, bounds.shape))
    np.testing.assert_allclose(accelerations,
                               np.broadcast_to(cfg.max_acceleration_m_s2, accelerations.shape))
    bounds, accelerations = velocity_envelope(np.array([6.0, 0.0, 0.0]), cfg)
    assert bounds[0, 0] == 6.0 and np.all(np.diff(bounds[:, 0]) <= 0.0)
    assert bounds[-1, 0] == pytest.approx(cfg.max_velocity_m_s[0])
    assert accelerations[0, 0] > cfg.max_acceleration_m_s2[0]  # 6 > v_max + a_max / K


# --- polytope -----------------------------------------------------------------------------

def test_dodecahedron_has_12_distinct_unit_normals_in_opposite_pairs():
    normals = DODECAHEDRON_NORMALS
    assert normals.shape == (12, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    gram = normals @ normals.T
    off_diagonal = gram[~np.eye(12, dtype=bool)]
    assert off_diagonal.max() < 1.0 - 1e-6
    # Regular dodecahedron: neighbouring faces at arccos(1/sqrt 5), and each face has its
    # opposite.
    np.testing.assert_allclose(np.sort(np.abs(off_diagonal))[::-1][:2], 1.0)
    assert np.allclose(np.sort(np.unique(np.round(np.abs(off_diagonal), 9))),
                       [1.0 / np.sqrt(5.0), 1.0])


def test_polytope_at_distance_d_contains_the_sphere_and_half_spaces_exclude_it(rng):
    d = 1.3
    directions = rng.normal(size=(2000, 3))
    on_sphere = d * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    assert np.all(on_sphere @ DODECAHEDRON_NORMALS.T <= d + 1e-12)
    # Every point of a chosen half-space eta^T x >= d lies outside the open sphere.
    points = rng.normal(scale=3.0, size=(2000, 3))
    for normal in DODECAHEDRON_NORMALS:
        inside = points @ normal >= d
        assert np.all(np.linalg.norm(points[inside], axis=1) >= d - 1e-12)


def test_face_selection_takes_the_largest_signed_distance(rng):
    uav = rng.normal(size=3)
    obstacles = rng.normal(size=(4, H + 1, 3))
    normals = select_normals(uav, obstacles)
    signed = (uav - obstacles) @ DODECAHEDRON_NORMALS.T
    np.testing.assert_allclose(np.einsum('ijk,ijk->ij', normals, uav - obstacles),
                               signed.max(axis=-1))
    tangent = select_normals(uav, obstacles, 'tangent')
    offsets = uav - obstacles
    np.testing.assert_allclose(tangent, offsets / np.linalg.norm(offsets, axis=-1,
                                                                 keepdims=True))
    # The dodecahedral face is within the face-to-vertex angle of the tangent plane.
    cosine = np.einsum('ijk,ijk->ij', normals, tangent)
    assert cosine.min() > 0.79


# --- backends agree, and the plans are valid ----------------------------------------------

@pytest.fixture(scope='module')
def planners():
    return (MpcPlanner(config(backend='osqp')), MpcPlanner(config(backend='cvxpy')),
            CvxpyBackend(config(backend='cvxpy'), hard_obstacles=True, hard_floor=True))


@pytest.fixture(scope='module')
def fast_planners():
    """One planner per backend checked against the oracle, by name."""
    return {backend: MpcPlanner(config(backend=backend)) for backend in FAST_BACKENDS}


@pytest.fixture(scope='module')
def instances():
    rng = np.random.default_rng(2024)
    return [crossing_instance(rng, obstacles=int(rng.integers(0, 6))) for _ in range(12)]


def _agreeing_plans(osqp_planner, cvxpy_planner, state, goal, obstacles):
    """
    Return both backends' plans of one instance (the first one cold).

    Checks first that they agree on the status, the optimal cost and the first command.
    """
    osqp_planner.reset()
    ours, oracle = osqp_planner.plan(state, goal, obstacles), cvxpy_planner.plan(
        state, goal, obstacles)
    assert ours.status == oracle.status == 'solved'
    assert ours.cost == pytest.approx(oracle.cost, rel=1e-3)
    np.testing.assert_allclose(ours.command, oracle.command, atol=0.05)
    return ours, oracle


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_backends_and_cvxpy_agree_on_cost_and_first_command(planners, fast_planners, instances,
                                                            backend):
    cvxpy_planner = planners[1]
    for state, goal, obstacles in instances:
        _agreeing_plans(fast_planners[backend], cvxpy_planner, state, goal, obstacles)


def test_plans_satisfy_dynamics_bounds_and_half_spaces(planners, fast_planners, instances):
    osqp_planner, cvxpy_planner, hard = planners
    cfg = osqp_planner.config
    v_max, a_max = np.array(cfg.max_velocity_m_s), np.array(cfg.max_acceleration_m_s2)
    gain = np.array(cfg.velocity_gain_per_s)
    feasible = 0
    for state, goal, obstacles in instances:
        hard_solution = hard.solve(osqp_planner.qp_data(state, goal, obstacles)[0])
        for planner in (*fast_planners.values(), cvxpy_planner):
            plan = planner.plan(state, goal, obstacles)
            assert not plan.fallback
            assert plan.states.shape == (H + 1, 6) and plan.inputs.shape == (H, 3)
            np.testing.assert_allclose(plan.states[0], state, atol=TOLERANCE)
            predicted = plan.states[:-1] @ planner.a_matrix.T + plan.inputs @ planner.b_matrix.T
            np.testing.assert_allclose(plan.states[1:], predicted, atol=TOLERANCE)
            assert np.all(np.abs(plan.states[1:, 3:]) <= v_max + TOLERANCE)
            assert np.all(np.abs(gain * (plan.inputs - plan.states[:-1, 3:]))
                          <= a_max + TOLERANCE)
            assert np.all(np.abs(plan.command) <= v_max)
            if hard_solution.solved:
                assert plan.max_violation_m <= TOLERANCE
        feasible += hard_solution.solved
    assert feasible >= len(instances) // 2  # the check above really ran


def test_exact_penalty_returns_the_hard_solution_when_one_exists(planners, instances):
    _, cvxpy_planner, hard = planners
    slack_weight = cvxpy_planner.config.slack_weight
    compared = 0
    for state, goal, obstacles in instances:
        data = cvxpy_planner.qp_data(state, goal, obstacles)[0]
        hard_solution = hard.solve(data)
        if not hard_solution.solved or not data.active.any():
            continue
        soft = cvxpy_planner.backend.solve(data)
        np.testing.assert_allclose(soft.states, hard_solution.states, atol=1e-4)
        np.testing.assert_allclose(soft.slacks_m, 0.0, atol=1e-6)
        # The margin the choice of slack_weight rests on: at every step, the sum of the
        # multipliers of the half-spaces that share the step's slack.
        per_step = np.abs(hard_solution.multipliers[data.active]).sum(axis=0)
        assert per_step.max() < slack_weight / 2
        compared += 1
    assert compared >= len(instances) // 3


def inside_margin_instance():
    """
    Return a UAV at rest 0.5 m from an obstacle centre with d = 1.1 m.

    The hard problem is infeasible, the slacks are positive (and at mu = 0 fixed by the start).
    """
    obstacle = np.array([1.0, 0.3, 1.5])
    state = np.array([0.6, 0.0, 1.5, 0.0, 0.0, 0.0])
    return state, np.array([6.0, 0.0, 1.5]), [ObstaclePrediction(np.tile(obstacle, (H + 1, 1)),
                                                                 0.5)]


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_backends_agree_with_cvxpy_when_slacks_are_positive(planners, fast_planners, backend):
    """
    Check that the backends agree with CVXPY where the penalty is active.

    The OSQP and DAQP QPs leave out the mu = 0 rows (their slack is a constant they compute), OSQP
    solves for the slacks in units of slack_unit_m, DAQP's condensed QP eliminates the states;
    none of this changes the soft problem's solution.
    """
    osqp_planner, cvxpy_planner = fast_planners[backend], planners[1]
    state, goal, obstacles = inside_margin_instance()
    data = osqp_planner.qp_data(state, goal, obstacles)[0]
    osqp_planner.reset()
    ours = osqp_planner.backend.solve(data, 'cold')
    oracle = cvxpy_planner.backend.solve(data)
    assert ours.solved and oracle.solved
    assert ours.slacks_m.max() > 0.1  # the penalty is really active
    np.testing.assert_allclose(ours.slacks_m, oracle.slacks_m, atol=TOLERANCE)
    cfg = osqp_planner.config
    cost = qp_cost(cfg, data, ours.states, ours.inputs, ours.slacks_m)
    assert cost == pytest.approx(qp_cost(cfg, data, oracle.states, oracle.inputs,
                                         oracle.slacks_m), rel=TOLERANCE)
    np.testing.assert_allclose(ours.inputs[0], oracle.inputs[0], atol=0.05)


@pytest.mark.parametrize('slack_unit_m', [1.0, 0.3])
def test_the_slack_unit_does_not_change_the_plan(planners, instances, slack_unit_m):
    reference_planner = planners[1]
    planner = MpcPlanner(config(backend='osqp', slack_unit_m=slack_unit_m))
    for state, goal, obstacles in instances[:6] + [inside_margin_instance()]:
        planner.reset()
        plan, oracle = planner.plan(state, goal, obstacles), reference_planner.plan(
            state, goal, obstacles)
        assert plan.status == 'solved'
        assert plan.cost == pytest.approx(oracle.cost, rel=TOLERANCE)


def test_a_large_primal_residual_is_refined_below_the_bound(instances):
    """
    Check that the continuation at refine_eps brings every violation below the bound.

    With loose first-pass tolerances and no polishing, the solves end with constraint violations
    far above the bound.
    """
    loose = {'eps_abs': 1e-2, 'eps_rel': 1e-2, 'polishing': False}
    bound = 1e-5
    backends = {False: MpcPlanner(config(backend='osqp', max_primal_residual_m=1.0, **loose)),
                True: MpcPlanner(config(backend='osqp', max_primal_residual_m=bound,
                                        refine_eps=1e-7, **loose))}
    worst = {True: 0.0, False: 0.0}
    for state, goal, obstacles in instances + [inside_margin_instance()]:
        for refined, planner in backends.items():
            data = planner.qp_data(state, goal, obstacles)[0]
            solution = planner.backend.solve(data, 'cold')
            assert solution.solved
            worst[refined] = max(worst[refined], _row_violation(planner, data, solution))
    assert worst[True] <= bound < worst[False]


def _row_violation(planner, data, solution):
    """
    Return the largest violation of any row of the QP.

    The rows are the dynamics, hard bounds, soft half-spaces (with their slacks) and slack signs
    [m, m/s, m/s^2].
    """
    cfg = planner.config
    states, inputs, slacks = solution.states, solution.inputs, solution.slacks_m
    gain = np.asarray(cfg.velocity_gain_per_s)
    dynamics = states[1:] - states[:-1] @ planner.a_matrix.T - inputs @ planner.b_matrix.T
    margins = (np.einsum('ijk,jk->ij', data.normals, states[:, :3]) + slacks
               - data.offsets_m)[data.active]  # slacks (H + 1,) shared by a step's rows
    floor_slacks = solution.floor_slacks_m
    floor = states[:, 2] + floor_slacks - data.floor_m
    return float(max(
        np.abs(dynamics).max(), np.abs(states[0] - data.state).max(),
        (np.abs(inputs) - np.asarray(cfg.max_velocity_m_s)).max(),
        (np.abs(gain * (inputs - states[:-1, 3:])) - data.acceleration_bounds_m_s2).max(),
        -margins.min(initial=0.0), -slacks.min(), -floor.min(), -floor_slacks.min()))


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_switched_off_slots_do_not_change_the_plan(planners, fast_planners, backend):
    """
    Check that obstacle slots switched off do not change the plan.

    Three obstacles, then one: the two freed slots keep their old normals in OSQP's A (only their
    bounds are switched off), DAQP's condensed QP drops their rows, and the plan still agrees with
    the oracle's (the warm start carried across the changes).
    """
    osqp_planner, cvxpy_planner = fast_planners[backend], planners[1]
    rng = np.random.default_rng(11)
    state, goal, obstacles = crossing_instance(rng, obstacles=3)
    osqp_planner.reset()
    for count in (3, 1, 0, 2):
        ours = osqp_planner.plan(state, goal, obstacles[:count])
        oracle = cvxpy_planner.plan(state, goal, obstacles[:count])
        assert ours.status == oracle.status == 'solved'
        assert ours.cost == pytest.approx(oracle.cost, rel=TOLERANCE)
        np.testing.assert_allclose(ours.command, oracle.command, atol=0.05)


# --- altitude floor -----------------------------------------------------------------------

FLOOR_M = MpcConfig().min_altitude_m
DIVE = (np.array([0.0, 0.0, 1.2, 1.5, 0.0, -1.0]), np.array([10.0, 0.0, 0.0]))  # goal below


def lowered(instance, drop_m=1.0):
    """
    Return a crossing instance moved ``drop_m`` down.

    The UAV is near (or below) the floor, goals and obstacles press it there.
    """
    state, goal, obstacles = instance
    down = np.array([0.0, 0.0, drop_m])
    return (state - np.concatenate([down, np.zeros(3)]), goal - down,
            [replace(o, positions=o.positions - down) for o in obstacles])


@pytest.fixture(scope='module')
def low_instances():
    rng = np.random.default_rng(77)
    return [lowered(crossing_instance(rng, obstacles=int(rng.integers(0, 4))))
            for _ in range(12)]


@pytest.mark.parametrize('backend', FAST_BACKENDS + ('cvxpy',))
def test_floor_holds_a_dive_towards_a_goal_below_it(backend):
    """
    Check that the plan of a dive towards a goal on the ground levels off at the floor.

    Descending at 1 m/s; without the floor the plan goes down to the goal.
    """
    planner = MpcPlanner(config(backend=backend))
    plan = planner.plan(*DIVE)
    assert plan.status == 'solved' and plan.max_violation_m <= TOLERANCE
    assert plan.states[:, 2].min() >= FLOOR_M - TOLERANCE
    assert plan.states[-1, 2] == pytest.approx(FLOOR_M, abs=0.01)  # pressed against it
    unfloored = MpcPlanner(config(backend=backend, altitude_floor=False)).plan(*DIVE)
    assert unfloored.states[:, 2].min() < 0.0
    assert planner.qp_data(*DIVE, [])[0].floor_m == FLOOR_M
    # Closed loop on the exact model: the UAV never sinks below the floor.
    state, lowest = DIVE[0], np.inf
    for _ in range(20):
        plan = planner.plan(state, DIVE[1])
        assert not plan.fallback
        state = planner.a_matrix @ state + planner.b_matrix @ plan.command
        lowest = min(lowest, state[2])
    assert FLOOR_M - TOLERANCE <= lowest < FLOOR_M + 0.05


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_a_start_on_the_ground_climbs_to_the_floor(planners, fast_planners, backend):
    """
    Check that a UAV at rest on the ground climbs to the floor and stays there.

    At z = 0 (below the floor: the hard problem is infeasible), with a goal on the ground, the plan
    climbs as fast as the bounds allow.
    """
    osqp_planner, cvxpy_planner = fast_planners[backend], planners[1]
    state, goal = np.zeros(6), np.array([4.0, 0.0, 0.0])
    v_max_z = osqp_planner.config.max_velocity_m_s[2]
    for planner in (osqp_planner, cvxpy_planner):
        planner.reset()
        plan = planner.plan(state, goal)
        assert plan.status == 'solved'
        assert plan.max_violation_m == pytest.approx(FLOOR_M)  # the start itself
        assert plan.command[2] == pytest.approx(v_max_z, abs=TOLERANCE)  # full climb
        reached = plan.states[:, 2] >= FLOOR_M - TOLERANCE
        assert reached[-1] and np.all(reached[np.argmax(reached):])  # reached and kept
    data = osqp_planner.qp_data(state, goal, [])[0]
    ours = osqp_planner.backend.solve(data, 'cold')
    oracle = cvxpy_planner.backend.solve(data)
    assert ours.floor_slacks_m[0] == pytest.approx(FLOOR_M)
    assert ours.floor_slacks_m[1:].max() > 0.1  # the penalty is really active
    np.testing.assert_allclose(ours.floor_slacks_m, oracle.floor_slacks_m, atol=TOLERANCE)
    cost = qp_cost(osqp_planner.config, data, ours.states, ours.inputs, ours.slacks_m,
                   ours.floor_slacks_m)
    assert cost == pytest.approx(qp_cost(osqp_planner.config, data, oracle.states,
                                         oracle.inputs, oracle.slacks_m), rel=TOLERANCE)
    # Flown on the exact model, the UAV is above the floor within a second and stays there.
    planner = MpcPlanner(config(backend=backend))
    heights = []
    for _ in range(15):
        plan = planner.plan(state, goal)
        state = planner.a_matrix @ state + planner.b_matrix @ plan.command
        heights.append(state[2])
    assert min(heights[5:]) >= FLOOR_M - TOLERANCE


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_backends_and_cvxpy_agree_with_the_floor_active(planners, fast_planners, low_instances,
                                                        backend):
    osqp_planner, cvxpy_planner = fast_planners[backend], planners[1]
    pressed = 0
    for state, goal, obstacles in low_instances:
        ours, oracle = _agreeing_plans(osqp_planner, cvxpy_planner, state, goal, obstacles)
        assert ours.max_violation_m == pytest.approx(oracle.max_violation_m, abs=0.01)
        pressed += bool(np.any(oracle.states[1:, 2] < FLOOR_M + TOLERANCE))
    assert pressed >= len(low_instances) // 2  # the floor really binds in most


def test_exact_penalty_holds_for_the_floor(planners, low_instances):
    """
    Check that the exact penalty holds for the floor.

    Where the hard problem (hard obstacles and hard floor) is feasible, the soft one returns its
    solution; the floor's multipliers stay below the penalty weight like the obstacles'.
    """
    _, cvxpy_planner, hard = planners
    slack_weight = cvxpy_planner.config.slack_weight
    compared, largest = 0, 0.0
    for state, goal, obstacles in low_instances + [(DIVE[0], DIVE[1], [])]:
        data = cvxpy_planner.qp_data(state, goal, obstacles)[0]
        hard_solution = hard.solve(data)
        if not hard_solution.solved:
            continue
        soft = cvxpy_planner.backend.solve(data)
        np.testing.assert_allclose(soft.states, hard_solution.states, atol=1e-4)
        np.testing.assert_allclose(soft.floor_slacks_m[1:], 0.0, atol=1e-6)  # [0]: the start
        largest = max(largest, float(np.abs(hard_solution.floor_multipliers).max()))
        compared += 1
    assert compared >= 4 and 1.0 < largest < slack_weight / 2


def test_the_floor_does_not_change_plans_far_above_it(planners, instances):
    """
    Check that the floor does not change plans far above it.

    At 2 m (the floor within the horizon's reach, its rows on, not binding) the plans are those of
    a planner without a floor; at 6 m the rows are switched off.
    """
    osqp_planner = planners[0]
    unfloored = MpcPlanner(config(backend='osqp', altitude_floor=False))
    up = np.array([0.0, 0.0, 4.0])
    compared = 0
    for state, goal, obstacles in instances:
        for lift in (np.zeros(3), up):
            lifted = (state + np.concatenate([lift, np.zeros(3)]), goal + lift,
                      [replace(o, positions=o.positions + lift) for o in obstacles])
            osqp_planner.reset()
            plan, reference = osqp_planner.plan(*lifted), unfloored.plan(*lifted)
            unfloored.reset()
            if reference.states[:, 2].min() < FLOOR_M + 0.2:
                continue  # close enough to the floor for it to bind
            assert plan.status == reference.status == 'solved'
            assert plan.cost == pytest.approx(reference.cost, rel=TOLERANCE)
            np.testing.assert_allclose(plan.command, reference.command, atol=0.02)
            compared += 1
    assert compared >= len(instances)
    data = osqp_planner.qp_data(*lifted)[0]
    assert not osqp_planner.backend._floor_active(data)
    assert osqp_planner.backend._floor_active(osqp_planner.qp_data(*DIVE, [])[0])


def test_a_shifted_plan_below_the_floor_is_not_reused():
    """
    Check that the fallback does not reuse a shifted plan that sinks below the floor.

    It is replaced by the escape of koopman_nav.mpc.fallback: braking would sink below the floor
    too, so it climbs.
    """
    planner = MpcPlanner(config(altitude_floor=False))
    first = planner.plan(*DIVE)
    floored = MpcPlanner(config(backend='osqp'))
    floored._last_plan = first
    floored.backend._solver.update_settings(max_iter=1)
    state = planner.a_matrix @ DIVE[0] + planner.b_matrix @ first.command
    plan = floored.plan(state, DIVE[1])
    assert plan.fallback and not plan.status.endswith('previous plan shifted')
    assert plan.max_violation_m == pytest.approx(
        max(0.0, FLOOR_M - plan.states[:, 2].min()), abs=1e-9)


# --- behaviour ----------------------------------------------------------------------------

def closed_loop(planner, state, goal, obstacle_path, radius, steps):
    """Fly the exact model under the planner; obstacle_path(t) -> (N, 3) centres at times t."""
    ts, horizon = planner.config.ts, planner.config.horizon_steps
    clearances, plans = [], []
    for step in range(steps):
        times = (step + np.arange(horizon + 1)) * ts
        prediction = ObstaclePrediction(obstacle_path(times), radius)
        plan = planner.plan(state, goal, [prediction])
        plans.append(plan)
        state = planner.a_matrix @ state + planner.b_matrix @ plan.command
        clearances.append(np.linalg.norm(state[:3] - obstacle_path(np.array([(step + 1) * ts]))
                                         [0]) - radius - planner.config.uav_radius_m)
    return state, np.array(clearances), plans


@pytest.mark.parametrize('polytope, lateral_m', [('dodecahedron', 0.0), ('tangent', 0.2)])
def test_uav_flying_head_on_at_an_obstacle_plans_around_it(polytope, lateral_m):
    """
    Check that a UAV flying head-on at an obstacle plans around it.

    Exactly head-on, the tilted dodecahedral faces pick a side; the tangent plane is then
    perpendicular to the route and symmetric, and the UAV only stops in front of it (safe, but a
    deadlock), so the tangent case is run 0.2 m off the axis.
    """
    planner = MpcPlanner(config(polytope=polytope))
    start = np.array([0.0, 0.0, 1.5, 2.0, 0.0, 0.0])
    goal = np.array([14.0, 0.0, 1.5])
    velocity = np.array([-0.5, 0.0, 0.0])  # coming straight at the UAV

    def path(times):
        return np.array([8.0, lateral_m, 1.5]) + np.outer(times, velocity)

    state, clearances, plans = closed_loop(planner, start, goal, path, 0.5, 45)
    assert not any(plan.fallback for plan in plans)
    assert clearances.min() > 0.0  # never touches the obstacle
    assert state[0] > path(np.array([45 * 0.2]))[0, 0] + 1.0  # and gets past it
    assert np.linalg.norm(state[:3] - goal) < 2.0


def test_uav_inside_the_safety_distance_moves_away():
    planner = MpcPlanner(config())
    obstacle = np.array([1.0, 0.3, 1.5])
    state = np.array([0.6, 0.0, 1.5, 0.0, 0.0, 0.0])  # 0.5 m from the centre, d = 1.1 m
    goal = np.array([6.0, 0.0, 1.5])
    prediction = ObstaclePrediction(np.tile(obstacle, (H + 1, 1)), 0.5)
    plan = planner.plan(state, goal, [prediction])
    assert plan.status == 'solved' and plan.max_violation_m > 0.0
    after = planner.a_matrix @ state + planner.b_matrix @ plan.command
    assert np.linalg.norm(after[:3] - obstacle) > np.linalg.norm(state[:3] - obstacle)
    assert np.linalg.norm(plan.states[-1, :3] - obstacle) > 1.1 - TOLERANCE


# An iteration budget of one, per backend: the solve fails.
ONE_ITERATION = {'osqp': {'max_iter': 1}, 'daqp': {'daqp_max_iter': 1}}


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_solver_failure_falls_back_to_a_finite_bounded_command(rng, backend):
    cfg = config(backend=backend, **ONE_ITERATION[backend])
    v_max = np.array(cfg.max_velocity_m_s)
    state, goal, obstacles = crossing_instance(rng)
    state[3:] = [3.5, -0.5, 1.4]  # faster than v_max: braking must still give a valid command
    plan = MpcPlanner(cfg).plan(state, goal, obstacles)
    assert plan.fallback and plan.status.startswith('fallback: solver status')
    assert plan.status.endswith('braking')
    assert np.all(np.isfinite(plan.command)) and np.all(np.abs(plan.command) <= v_max)
    assert np.all(np.abs(plan.states[-1, 3:]) < np.abs(state[3:]))  # it brakes


@pytest.mark.parametrize('backend, message', [('osqp', 'maximum iterations'),
                                              ('daqp', 'iteration limit')])
def test_failure_after_a_good_plan_shifts_the_previous_plan(backend, message):
    planner = MpcPlanner(config(backend=backend))
    state, goal = np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0]), np.array([8.0, 0.0, 1.5])
    first = planner.plan(state, goal, [])
    assert first.status == 'solved'
    # Force the next solve to fail: an iteration budget of one (the backend's copy of the
    # configuration, as the planner's own is frozen).
    planner.backend.config = replace(planner.config, **ONE_ITERATION[backend])
    if backend == 'osqp':
        planner.backend._solver.update_settings(max_iter=1)
    state = planner.a_matrix @ state + planner.b_matrix @ first.command
    second = planner.plan(state, goal, [])
    assert second.fallback and second.status.endswith('previous plan shifted')
    np.testing.assert_allclose(second.command, first.inputs[1])
    assert message in second.status


def test_warm_start_cuts_the_iterations_of_a_repeated_solve(rng):
    backend = OsqpBackend(config())
    planner = MpcPlanner(config())
    state, goal, obstacles = crossing_instance(rng, obstacles=4)
    data = planner.qp_data(state, goal, obstacles)[0]
    cold = backend.solve(data, 'cold')
    warm = backend.solve(data, 'previous')
    assert cold.solved and warm.solved
    assert warm.iterations < cold.iterations
    assert warm.iterations <= 25  # one termination check: already at the optimum


@pytest.mark.integration
def test_receding_horizon_warm_start_does_not_cost_iterations():
    """
    Check that OSQP's warm start saves iterations, summed over thirty closed-loop runs.

    On a single run ADMM from the shifted guess can take more iterations than from zeros; thirty
    runs, since the altitude floor binds in some of them.
    """
    totals = {True: 0, False: 0}
    for seed in range(1, 31):
        state, goal, obstacles = crossing_instance(np.random.default_rng(seed), obstacles=2)
        for warm_start in (True, False):
            planner = MpcPlanner(config(backend='osqp', warm_start=warm_start))
            x = state.copy()
            for step in range(10):
                shifted = [replace(o, positions=np.vstack([o.positions[step:],
                                                           np.repeat(o.positions[-1:], step, 0)]))
                           for o in obstacles]
                plan = planner.plan(x, goal, shifted)
                totals[warm_start] += plan.iterations
                x = planner.a_matrix @ x + planner.b_matrix @ plan.command
    assert totals[True] < totals[False]


@pytest.mark.integration
def test_daqp_warm_start_cuts_the_iterations_of_the_receding_horizon():
    """
    Check that DAQP's warm start cuts the iterations of the receding horizon.

    DAQP takes its initial active set from the shifted previous solution: over the same thirty
    closed-loop runs as above, well under two thirds of the cold iterations.
    """
    totals = {True: 0, False: 0}
    for seed in range(1, 31):
        state, goal, obstacles = crossing_instance(np.random.default_rng(seed), obstacles=2)
        for warm_start in (True, False):
            planner = MpcPlanner(config(backend='daqp', warm_start=warm_start))
            x = state.copy()
            for step in range(10):
                shifted = [replace(o, positions=np.vstack([o.positions[step:],
                                                           np.repeat(o.positions[-1:], step, 0)]))
                           for o in obstacles]
                plan = planner.plan(x, goal, shifted)
                assert plan.status == 'solved'
                totals[warm_start] += plan.iterations
                x = planner.a_matrix @ x + planner.b_matrix @ plan.command
    assert totals[True] < 0.6 * totals[False]


@pytest.mark.parametrize('backend', FAST_BACKENDS)
def test_faster_than_v_max_is_still_solved_within_the_bounds(backend):
    planner = MpcPlanner(config(backend=backend))
    plan = planner.plan(np.array([0.0, 0.0, 1.5, 5.0, -3.0, 0.0]), np.array([10.0, 0.0, 1.5]))
    assert plan.status == 'solved'
    assert np.all(np.abs(plan.command) <= np.array(planner.config.max_velocity_m_s))
    assert np.all(np.abs(plan.states[-1, 3:]) <= np.array(planner.config.max_velocity_m_s)
                  + TOLERANCE)


def test_more_than_m_max_obstacles_keeps_the_nearest():
    planner = MpcPlanner(config(max_obstacles=2))
    far = [ObstaclePrediction(np.tile([x, 5.0, 1.5], (H + 1, 1)), 0.3) for x in (20.0, 30.0)]
    near = ObstaclePrediction(np.tile([3.0, 0.0, 1.5], (H + 1, 1)), 0.3)
    plan = planner.plan(np.array([0.0, 0.0, 1.5, 0.0, 0.0, 0.0]), np.array([6.0, 0.0, 1.5]),
                        far + [near])
    assert plan.obstacles_dropped == 1 and plan.status == 'solved'
    data, dropped = planner.qp_data(np.zeros(6), np.ones(3), far + [near])
    assert dropped == 1
    np.testing.assert_allclose(data.offsets_m[1, 0] - data.normals[1, 0] @ near.positions[0],
                               0.3 + 0.3 + planner.config.safety_margin_m)


def test_reference_is_clipped_towards_the_uav():
    planner = MpcPlanner(config())
    plan = planner.plan(np.zeros(6), np.array([100.0, 0.0, 0.0]))
    np.testing.assert_allclose(plan.reference, [planner.config.max_reference_distance_m, 0, 0])
    assert plan.command[0] > 0.0


# --- argument errors ----------------------------------------------------------------------

@pytest.mark.parametrize('state, goal, message', [
    (np.zeros(5), np.zeros(3), r'state: expected shape \(6,\)'),
    (np.full(6, np.nan), np.zeros(3), 'state: expected finite values'),
    (np.zeros(6), [0.0, np.inf, 0.0], 'goal: expected finite values'),
    (np.zeros(6), 'home', 'goal: expected 3 numbers'),
])
def test_bad_state_or_goal_is_a_value_error_naming_it(state, goal, message):
    with pytest.raises(ValueError, match=message):
        MpcPlanner(config()).plan(state, goal, [])


def test_bad_obstacles_are_value_errors_naming_them():
    planner = MpcPlanner(config())
    with pytest.raises(ValueError, match='radius: expected a finite number >= 0'):
        ObstaclePrediction(np.zeros((H + 1, 3)), -0.1)
    with pytest.raises(ValueError, match='positions: expected finite values'):
        ObstaclePrediction(np.full((H + 1, 3), np.nan), 0.1)
    short = ObstaclePrediction(np.zeros((H, 3)), 0.1)
    with pytest.raises(ValueError, match=r'obstacles\[0\]\.positions: expected shape \(16, 3\)'):
        planner.plan(np.zeros(6), np.ones(3), [short])
    with pytest.raises(ValueError, match=r'obstacles\[1\]: expected an ObstaclePrediction'):
        planner.plan(np.zeros(6), np.ones(3), [ObstaclePrediction(np.zeros((H + 1, 3)), 0.1),
                                               np.zeros((H + 1, 3))])


# --- command latency ----------------------------------------------------------------------

LATENCY_S = 0.05


def test_a_latency_above_ts_is_a_value_error():
    with pytest.raises(ValueError, match='command_latency_s: expected at most ts'):
        MpcConfig(command_latency_s=0.3)


def test_the_plan_starts_where_the_command_takes_effect():
    """
    Check that the plan starts where the command takes effect.

    x_0 is the measured state propagated over the latency with the command in force: the measured
    velocity on the first call, then the previous plan's command, or the one given.
    """
    planner = MpcPlanner(config(command_latency_s=LATENCY_S))
    lead_a, lead_b = discretize(np.asarray(planner.config.velocity_gain_per_s), LATENCY_S)
    state, goal = np.array([0.0, 0.0, 1.5, 1.0, -0.5, 0.0]), np.array([8.0, 0.0, 1.5])
    first = planner.plan(state, goal)
    np.testing.assert_allclose(first.states[0], lead_a @ state + lead_b @ state[3:])
    assert first.lead_s == LATENCY_S
    second = planner.plan(state, goal)
    np.testing.assert_allclose(second.states[0], lead_a @ state + lead_b @ first.command)
    given = np.array([0.0, 0.0, 0.0])
    third = planner.plan(state, goal, previous_command=given)
    np.testing.assert_allclose(third.states[0], lead_a @ state + lead_b @ given)
    planner.reset()
    np.testing.assert_allclose(planner.plan(state, goal).states[0], first.states[0])
    assert MpcPlanner(config()).plan(state, goal).states[0].tolist() == state.tolist()


def test_obstacle_predictions_are_interpolated_to_the_plans_times():
    """
    Check that obstacle predictions are interpolated to the plan's times.

    With the plan ahead of the measurement by the latency, a mover's half-spaces are those of its
    centres latency later (linear between the samples, extrapolated past mu = H).
    """
    planner = MpcPlanner(config(command_latency_s=LATENCY_S))
    ts = planner.config.ts
    velocity = np.array([-1.0, 0.5, 0.0])
    start = np.array([6.0, 0.0, 1.5])
    times = np.arange(H + 1) * ts
    mover = ObstaclePrediction(start + np.outer(times, velocity), 0.4)
    plan = planner.plan(np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0]), np.array([10.0, 0.0, 1.5]),
                        [mover])
    later = start + np.outer(times + LATENCY_S, velocity)
    distance = 0.4 + planner.config.uav_radius_m + planner.config.safety_margin_m
    normals = plan.half_space_normals[0]
    np.testing.assert_allclose(plan.half_space_offsets_m[0],
                               distance + np.einsum('ij,ij->i', normals, later))


def _fly_plan_on_the_simulator(planner, velocity_m_s, goal_offset_m):
    """
    Fly a plan open loop on the simulator's UAV and return its tracking errors.

    Plan from steady flight at ``velocity_m_s`` (3,) (3 m up, clear of the floor), send the plan's
    inputs one per Ts, and return the largest differences between planned and flown positions [m]
    and velocities [m/s] at the plan's times, per axis: (2, 3).
    """
    from koopman_nav.sim.uav import UavModel, UavSimConfig

    cfg = planner.config
    uav = UavModel(UavSimConfig(command_latency_s=LATENCY_S), [0.0, 0.0, 3.0])
    command = np.asarray(velocity_m_s, dtype=np.float64)
    uav.command(command)
    uav.advance(5.0)  # steady flight
    plan = planner.plan(np.concatenate([uav.position, uav.velocity]),
                        uav.position + goal_offset_m, previous_command=command)
    substeps = 40
    start, flown = uav.time_s, {}
    for reference in plan.inputs:
        uav.command(reference)
        for _ in range(substeps):
            uav.advance(cfg.ts / substeps)
            flown[round((uav.time_s - start) / (cfg.ts / substeps))] = np.concatenate(
                [uav.position, uav.velocity])
    errors = []
    for step in range(cfg.horizon_steps):
        key = round((plan.lead_s + step * cfg.ts) / (cfg.ts / substeps))
        if key in flown:
            errors.append(np.abs(flown[key] - plan.states[step]))
    return np.max(errors, axis=0).reshape(2, 3)


def test_the_planned_stop_matches_the_simulated_vehicle():
    """
    Check that a planned full stop from 2 m/s matches the simulated vehicle.

    On the simulator's UAV (50 ms latency, 50 ms actuator lag, the vehicle the planner is tuned
    for): planned from the latency-compensated state, the flown stop follows the plan within a few
    centimetres; planned from the measured state, it lags it by about three times that, as much
    as the margin's tolerance.
    """
    cruise, stop = [2.0, 0.0, 0.0], np.array([0.5, 0.0, 0.0])
    compensated = _fly_plan_on_the_simulator(MpcPlanner(config(command_latency_s=LATENCY_S)),
                                             cruise, stop)[:, 0]
    uncompensated = _fly_plan_on_the_simulator(MpcPlanner(config()), cruise, stop)[:, 0]
    assert compensated[0] < 0.06 and compensated[1] < 0.1
    assert uncompensated[0] > 2.5 * compensated[0] and uncompensated[1] > 0.15


@pytest.mark.parametrize('vertical_m_s, offset_z_m', [(0.0, 3.0), (0.0, -2.0), (1.0, 0.2)])
def test_planned_climbs_and_descents_match_the_simulated_vehicle(vertical_m_s, offset_z_m):
    """
    Check that planned climbs, descents and vertical stops match the simulated vehicle.

    With the simulator's vertical gain (PX4 MPC_Z_VEL_P_ACC = 4) they are flown within
    centimetres; with the default 1.8 on z the vehicle is decimetres off its plan (the default
    stays: see MpcConfig.velocity_gain_per_s).
    """
    cruise, offset = [1.0, 0.0, vertical_m_s], np.array([2.0, 0.0, offset_z_m])
    matched = _fly_plan_on_the_simulator(
        MpcPlanner(config(command_latency_s=LATENCY_S, velocity_gain_per_s=(1.8, 1.8, 4.0))),
        cruise, offset)[:, 2]
    slow = _fly_plan_on_the_simulator(
        MpcPlanner(config(command_latency_s=LATENCY_S, velocity_gain_per_s=(1.8, 1.8, 1.8))),
        cruise, offset)[:, 2]
    assert matched[0] < 0.05 and matched[1] < 0.05
    assert slow[0] > 0.2


# --- the half-spaces on the plan ----------------------------------------------------------

def test_the_plan_carries_the_half_spaces_it_kept(rng):
    planner = MpcPlanner(config(max_obstacles=2))
    far = ObstaclePrediction(np.tile([30.0, 5.0, 1.5], (H + 1, 1)), 0.3)
    state, goal, obstacles = crossing_instance(rng, obstacles=2)
    plan = planner.plan(state, goal, [far] + obstacles)
    assert plan.status == 'solved' and plan.obstacles_dropped == 1
    assert plan.half_space_normals.shape == (2, H + 1, 3)
    assert plan.half_space_offsets_m.shape == (2, H + 1)
    assert plan.half_space_obstacles.tolist() == [1, 2]  # the far one dropped
    np.testing.assert_allclose(np.linalg.norm(plan.half_space_normals, axis=-1), 1.0)
    data = planner.qp_data(state, goal, obstacles)[0]
    np.testing.assert_array_equal(plan.half_space_normals, data.normals[data.active])
    np.testing.assert_array_equal(plan.half_space_offsets_m, data.offsets_m[data.active])
    margins = (np.einsum('ijk,jk->ij', plan.half_space_normals, plan.states[:, :3])
               - plan.half_space_offsets_m)
    assert -margins.min(initial=0.0) == pytest.approx(plan.max_violation_m, abs=1e-9)
    empty = planner.plan(state, goal)
    assert empty.half_space_normals.shape == (0, H + 1, 3)
    assert empty.half_space_obstacles.size == 0
    fallback = MpcPlanner(config(daqp_max_iter=1)).plan(state, goal, obstacles)
    assert fallback.fallback and fallback.half_space_offsets_m.shape == (2, H + 1)
