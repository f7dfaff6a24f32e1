"""The planner's model against the simulated vehicle (PX4's loop gains, latency, actuator lag)."""

from koopman_nav.mpc import discretize, MpcConfig, MpcPlanner, ObstaclePrediction
from koopman_nav.sim.uav import UavModel, UavSimConfig
import numpy as np
import pytest

# The model before it matched the vehicle: K_vel 1.8 on every axis, no actuator lag, vertical
# acceleration bound 3 (the latency compensation was already there).
OLD_MODEL = {'velocity_gain_per_s': (1.8, 1.8, 1.8), 'actuator_time_constant_s': 0.0,
             'max_acceleration_m_s2': (3.0, 3.0, 3.0)}
FIRST_STEPS = 6  # the plan's first steps compared (1.2 s: the ones the receding horizon flies)
SUBSTEPS = 40  # simulator steps per Ts


def _planned_and_flown(planner, velocity_m_s, goal_offset_m):
    """
    Plan from steady flight at ``velocity_m_s`` on the simulator's UAV and fly the plan.

    The UAV is the simulator's (its defaults: PX4's gains and limits, 50 ms latency, 50 ms
    actuator lag), 3 m up; the plan's inputs are sent open loop one per Ts. Returns the planned
    and the flown states at the plan's times, (FIRST_STEPS, 6) each.
    """
    uav = UavModel(UavSimConfig(), [0.0, 0.0, 3.0])
    command = np.asarray(velocity_m_s, dtype=np.float64)
    uav.command(command)
    uav.advance(5.0)  # steady flight
    plan = planner.plan(np.concatenate([uav.position, uav.velocity]),
                        uav.position + np.asarray(goal_offset_m), previous_command=command)
    ts = planner.config.ts
    start, flown = uav.time_s, {}
    for reference in plan.inputs:
        uav.command(reference)
        for _ in range(SUBSTEPS):
            uav.advance(ts / SUBSTEPS)
            flown[round((uav.time_s - start) / (ts / SUBSTEPS), 3)] = np.concatenate(
                [uav.position, uav.velocity])
    # The plan's times, lead_s + mu Ts, fall between the simulator's steps: the nearest one.
    keys = np.array(sorted(flown))
    times = [(plan.lead_s + mu * ts) / (ts / SUBSTEPS) for mu in range(FIRST_STEPS)]
    states = np.array([flown[keys[np.argmin(np.abs(keys - time))]] for time in times])
    return plan.states[:FIRST_STEPS], states


def _errors(planner, velocity_m_s, goal_offset_m):
    """Largest |planned - flown| over the first steps: position [m] and velocity [m/s], (2, 3)."""
    planned, flown = _planned_and_flown(planner, velocity_m_s, goal_offset_m)
    return np.abs(planned - flown).max(axis=0).reshape(2, 3)


def test_a_planned_hard_stop_from_2_m_s_is_flown_as_planned():
    """
    Check a hard stop from 2 m/s, the issue's case, against the simulated vehicle.

    The goal 0.5 m ahead: the plan brakes at the acceleration bound. With the lag in the model
    the flown stop follows the plan's first steps to 2.5 cm; the old model (1.8 1/s, no lag,
    latency compensated) is 4 cm off.
    """
    cruise, stop = [2.0, 0.0, 0.0], [0.5, 0.0, 0.0]
    matched = _errors(MpcPlanner(MpcConfig()), cruise, stop)[:, 0]
    old = _errors(MpcPlanner(MpcConfig(**OLD_MODEL)), cruise, stop)[:, 0]
    assert matched[0] < 0.025 and matched[1] < 0.08
    assert old[0] > 0.035


@pytest.mark.parametrize('vertical_m_s, offset_z_m', [(0.0, 3.0), (0.0, -2.0), (1.0, 0.2)])
def test_planned_vertical_manoeuvres_are_flown_as_planned(vertical_m_s, offset_z_m):
    """
    Check a climb from hover, a descent and a stopped climb against the simulated vehicle.

    The vehicle's vertical loop is PX4's 4 1/s (MPC_Z_VEL_P_ACC): the model with that gain and
    the lag follows it to 3 cm; the old model (1.8 1/s) is decimetres off.
    """
    cruise, offset = [1.0, 0.0, vertical_m_s], [2.0, 0.0, offset_z_m]
    matched = _errors(MpcPlanner(MpcConfig()), cruise, offset)[:, 2]
    old = _errors(MpcPlanner(MpcConfig(**OLD_MODEL)), cruise, offset)[:, 2]
    assert matched[0] < 0.03 and matched[1] < 0.1
    assert old[0] > 0.1


def test_a_braking_plan_stays_within_the_vehicles_acceleration_limits():
    """
    Check that the plan never asks for more than the vehicle's limits (no saturation).

    The vehicle's own command K_vel (u - v) at the start of each planned step stays within its
    limits (5 m/s^2 horizontal, 4 up, 3 down), so the flown response is the modelled one.
    """
    vehicle = UavSimConfig()
    for cruise, offset in (([2.0, 0.0, 0.0], [0.5, 0.0, 0.0]), ([1.0, 0.0, 1.0], [2.0, 0.0, 0.2]),
                           ([1.0, 0.0, -1.0], [2.0, 0.0, -0.2])):
        planner = MpcPlanner(MpcConfig())
        planned, _ = _planned_and_flown(planner, cruise, offset)
        plan = planner.plan(planned[0], planned[0, :3] + offset, previous_command=cruise)
        gain = np.array(planner.config.velocity_gain_per_s)
        command = gain * (plan.inputs - plan.states[:-1, 3:])
        assert np.all(np.hypot(command[:, 0], command[:, 1])
                      <= vehicle.max_acceleration_xy_m_s2 + 1e-9)
        assert np.all(command[:, 2] <= vehicle.max_acceleration_up_m_s2 + 1e-9)
        assert np.all(command[:, 2] >= -vehicle.max_acceleration_down_m_s2 - 1e-9)


def test_the_model_is_the_lagged_loops_slow_pole_and_its_fast_pole_a_delay():
    config = MpcConfig(velocity_gain_per_s=(1.8, 1.8, 4.0), actuator_time_constant_s=0.05,
                       command_latency_s=0.05)
    tau = 0.05
    for gain, model, delay in zip(config.velocity_gain_per_s, config.model_gain_per_s,
                                  config.lag_delay_s):
        # The poles of K / (tau s^2 + s + K) are -model and -1 / delay.
        assert tau * model ** 2 - model + gain == pytest.approx(0.0, abs=1e-12)
        assert tau / delay ** 2 - 1.0 / delay + gain == pytest.approx(0.0, abs=1e-9)
        assert 1.0 / model + delay == pytest.approx(1.0 / gain)  # the loop's mean delay
    assert config.model_gain_per_s[0] == pytest.approx(2.0)
    assert config.lead_s == pytest.approx(0.05 + 1.0 / 18.0)
    planner = MpcPlanner(config)
    state = np.array([0.0, 0.0, 2.0, 2.0, 0.0, 0.5])
    plan = planner.plan(state, np.array([10.0, 0.0, 2.0]), previous_command=state[3:])
    lead_a, lead_b = discretize(np.asarray(config.model_gain_per_s), config.lead_s)
    np.testing.assert_allclose(plan.states[0], lead_a @ state + lead_b @ state[3:])
    assert plan.lead_s == config.lead_s
    plain = MpcConfig(actuator_time_constant_s=0.0)
    assert plain.model_gain_per_s == plain.velocity_gain_per_s
    assert plain.lead_s == plain.command_latency_s


@pytest.mark.parametrize('options, message', [
    ({'actuator_time_constant_s': -0.01}, 'actuator_time_constant_s'),
    ({'actuator_time_constant_s': 0.07}, r'actuator_time_constant_s: expected below 1 / \(4'),
    ({'actuator_time_constant_s': float('nan')}, 'actuator_time_constant_s'),
])
def test_a_bad_lag_is_a_value_error_naming_it(options, message):
    with pytest.raises(ValueError, match=message):
        MpcConfig(**options)


def test_a_lead_beyond_ts_interpolates_the_predictions_past_one_step():
    """
    Check a ts shorter than the lead (10 Hz planning with the lag's delay): a valid planner.

    The half-spaces are those of a mover's centres lead_s after each sample, extrapolated past
    the last one.
    """
    config = MpcConfig(ts=0.1, horizon_steps=10)
    assert config.lead_s > config.ts
    planner = MpcPlanner(config)
    times = np.arange(11)[:, None] * config.ts
    velocity, start = np.array([-1.0, 0.5, 0.0]), np.array([5.0, 0.0, 1.5])
    mover = ObstaclePrediction(start + times * velocity, 0.4)
    plan = planner.plan(np.array([0.0, 0.0, 1.5, 1.0, 0.0, 0.0]), np.array([10.0, 0.0, 1.5]),
                        [mover])
    assert plan.status == 'solved' and plan.lead_s == config.lead_s
    later = start + (times + config.lead_s) * velocity
    distance = 0.4 + config.uav_radius_m + config.safety_margin_m
    normals = plan.half_space_normals[0]
    np.testing.assert_allclose(plan.half_space_offsets_m[0],
                               distance + np.einsum('ij,ij->i', normals, later), atol=1e-12)
