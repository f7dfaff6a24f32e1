"""
The evasive fallback (koopman_nav.mpc.fallback).

A mover heading at a UAV whose QP fails must not just stop; braking stays the choice when it
is safe.
"""

from __future__ import annotations

from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction
from koopman_nav.mpc.fallback import (better_escape, BRAKING, ESCAPE_GAIN_M, escape_plan, EVASION,
                                      prediction_arrays)
from koopman_nav.mpc.model import QpSolution, ramped_inputs
import numpy as np
import pytest

RADIUS_M = 0.5  # [m] the mover
SPEED_M_S = 1.5  # [m/s] its speed, straight at the UAV
STEPS = 30  # [-] control periods flown (6 s: the mover passes the UAV's start)


def _failing(planner: MpcPlanner) -> MpcPlanner:
    """Make every QP solve fail (the backend reports no solution), whatever the backend."""
    horizon = planner.config.horizon_steps

    def solve(data, warm):
        return QpSolution(states=np.full((horizon + 1, 6), np.nan),
                          inputs=np.full((horizon, 3), np.nan),
                          slacks_m=np.full(horizon + 1, np.nan), solved=False,
                          status='forced failure', iterations=0, solver_time_s=0.0)

    planner.backend.solve = solve
    return planner


def _mover(times: np.ndarray) -> np.ndarray:
    """(N, 3) centres: from 5 m ahead on +x, straight at the UAV's start at SPEED_M_S."""
    return np.array([5.0, 0.0, 2.0]) + np.outer(times, [-SPEED_M_S, 0.0, 0.0])


def _fly(planner: MpcPlanner, brake_only: bool) -> tuple[float, list[str]]:
    """
    Hover at the goal (0, 0, 2), in the mover's way, with the exact model.

    Returns the smallest clearance [m] and the plans' statuses.
    """
    config = planner.config
    state = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    goal = np.array([0.0, 0.0, 2.0])
    clearances, statuses = [], []
    for step in range(STEPS):
        times = (step + np.arange(config.horizon_steps + 1)) * config.ts
        prediction = ObstaclePrediction(_mover(times), RADIUS_M)
        if brake_only:
            command = np.zeros(3)
        else:
            plan = planner.plan(state, goal, [prediction])
            command = plan.command
            statuses.append(plan.status)
        state = planner.a_matrix @ state + planner.b_matrix @ command
        centre = _mover(np.array([(step + 1) * config.ts]))[0]
        clearances.append(np.linalg.norm(state[:3] - centre) - RADIUS_M - config.uav_radius_m)
    return min(clearances), statuses


def test_a_mover_heading_at_the_uav_is_evaded_not_waited_for():
    planner = _failing(MpcPlanner(MpcConfig()))
    braking, _ = _fly(planner, brake_only=True)
    assert braking < 0.0  # holding still, the mover hits the UAV
    evading, statuses = _fly(_failing(MpcPlanner(MpcConfig())), brake_only=False)
    assert all(status.startswith('fallback: solver status') for status in statuses)
    assert any(status.endswith(EVASION) for status in statuses)
    assert evading > 0.0  # the escape keeps it clear


def test_the_escape_scores_better_than_braking_and_moves():
    config = MpcConfig()
    planner = MpcPlanner(config)
    state = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    times = np.arange(config.horizon_steps + 1) * config.ts
    centres, distances = prediction_arrays([ObstaclePrediction(_mover(times), RADIUS_M)],
                                           config)
    inputs, states, action, score = escape_plan(planner.a_matrix, planner.b_matrix, state,
                                                state[:3], centres, distances, config,
                                                config.min_altitude_m)
    assert action == EVASION and score >= 0.0
    assert np.linalg.norm(inputs[0]) > 0.0
    assert np.all(np.abs(inputs) <= np.asarray(config.max_velocity_m_s) + 1e-12)


def test_braking_is_kept_when_it_is_safe():
    config = MpcConfig()
    planner = _failing(MpcPlanner(config))
    state = np.array([0.0, 0.0, 2.0, 0.5, 0.0, 0.0])
    far = ObstaclePrediction(np.tile([10.0, 5.0, 2.0], (config.horizon_steps + 1, 1)), 0.5)
    plan = planner.plan(state, np.array([20.0, 0.0, 2.0]), [far])
    assert plan.fallback and plan.status.endswith(BRAKING)
    assert np.linalg.norm(plan.states[-1, 3:]) < np.linalg.norm(state[3:])


@pytest.mark.parametrize('velocity', [(0.0, 0.0, 0.0), (3.5, -0.5, 1.4)])
def test_the_fallback_command_is_finite_and_bounded(velocity):
    config = MpcConfig()
    planner = _failing(MpcPlanner(config))
    state = np.array([0.0, 0.0, 2.0, *velocity])
    times = np.arange(config.horizon_steps + 1) * config.ts
    plan = planner.plan(state, np.array([10.0, 0.0, 2.0]),
                        [ObstaclePrediction(_mover(times), RADIUS_M)])
    assert plan.fallback
    assert np.all(np.isfinite(plan.command))
    assert np.all(np.abs(plan.command) <= np.asarray(config.max_velocity_m_s))


def test_an_infeasible_qp_plan_is_replaced_only_by_a_clearly_better_escape():
    config = MpcConfig()
    planner = MpcPlanner(config)
    state = np.array([0.0, 0.0, 2.0, 0.0, 0.0, 0.0])
    times = np.arange(config.horizon_steps + 1) * config.ts
    centres, distances = prediction_arrays([ObstaclePrediction(_mover(times), RADIUS_M)],
                                           config)
    staying = np.tile(state, (config.horizon_steps + 1, 1))  # a plan that waits for the hit
    escape = better_escape(planner.a_matrix, planner.b_matrix, state, state[:3], centres,
                           distances, config, config.min_altitude_m, staying)
    assert escape is not None
    inputs, states, score, qp_score = escape
    assert qp_score < 0.0 and score >= qp_score + ESCAPE_GAIN_M
    far = centres + np.array([0.0, 20.0, 0.0])  # the same plan, nothing near: kept
    assert better_escape(planner.a_matrix, planner.b_matrix, state, state[:3], far,
                         distances, config, config.min_altitude_m, staying) is None


def test_the_batched_ramps_are_the_single_ramps_number_for_number():
    config = MpcConfig()
    planner = MpcPlanner(config)
    rng = np.random.default_rng(3)
    for _ in range(20):
        state = np.concatenate([rng.uniform(-5.0, 5.0, 3), rng.uniform(-3.0, 3.0, 3)])
        targets = rng.uniform(-3.0, 3.0, size=(7, 3))
        inputs, states = ramped_inputs(planner.a_matrix, planner.b_matrix, state, targets,
                                       config)
        assert inputs.shape == (7, config.horizon_steps, 3)
        for index, target in enumerate(targets):
            single_inputs, single_states = ramped_inputs(planner.a_matrix, planner.b_matrix,
                                                         state, target, config)
            assert np.array_equal(inputs[index], single_inputs)
            assert np.array_equal(states[index], single_states)
