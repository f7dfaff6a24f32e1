"""
Property tests of the core: frame conversions, MPC command bounds, tracker id stability.

Each property holds for every input hypothesis draws; a failure prints the smallest input found.
"""

import math

from hypothesis import assume, given, settings, strategies as st
from koopman_nav.mavlink import frames, protocol
from koopman_nav.mpc import MpcConfig, MpcPlanner, ObstaclePrediction
from koopman_nav.perception import Detections
from koopman_nav.tracking import Tracker, TrackerConfig
import numpy as np
from pymavlink.dialects.v20 import common as mavlink
import pytest

pytestmark = pytest.mark.property

FLOATS = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
VECTORS = st.lists(FLOATS, min_size=3, max_size=3).map(np.array)
ANGLES = st.floats(-20.0 * math.pi, 20.0 * math.pi, allow_nan=False)


@given(vectors=st.lists(VECTORS, min_size=1, max_size=8).map(np.stack))
def test_enu_ned_round_trip_is_exact_and_keeps_lengths(vectors):
    ned = frames.enu_to_ned(vectors)
    assert np.array_equal(frames.ned_to_enu(ned), vectors)
    assert np.array_equal(np.abs(ned).sum(axis=-1), np.abs(vectors).sum(axis=-1))
    # Up in ENU is down in NED, and east is NED's second axis.
    assert np.array_equal(ned[..., 2], -vectors[..., 2])
    assert np.array_equal(ned[..., 1], vectors[..., 0])


@given(yaw=ANGLES)
def test_yaw_round_trip_gives_the_same_heading(yaw):
    back = frames.yaw_enu_to_ned(frames.yaw_ned_to_enu(yaw))
    assert math.isclose(math.cos(back), math.cos(yaw), abs_tol=1e-9)
    assert math.isclose(math.sin(back), math.sin(yaw), abs_tol=1e-9)
    assert -math.pi <= back < math.pi


@given(roll=st.floats(-3.1, 3.1), pitch=st.floats(-1.5, 1.5), yaw=st.floats(-3.1, 3.1))
def test_attitude_round_trip_through_the_enu_flu_quaternion(roll, pitch, yaw):
    quaternion = frames.euler_ned_frd_to_quaternion_enu_flu(roll, pitch, yaw)
    assert math.isclose(float(np.linalg.norm(quaternion)), 1.0, abs_tol=1e-12)
    back = frames.quaternion_enu_flu_to_euler_ned_frd(quaternion)
    for got, wanted in zip(back, (roll, pitch, yaw)):
        assert math.isclose(math.cos(got), math.cos(wanted), abs_tol=1e-7)
        assert math.isclose(math.sin(got), math.sin(wanted), abs_tol=1e-7)


@given(velocity_enu=st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3).map(np.array))
def test_a_velocity_setpoint_on_the_wire_decodes_to_the_enu_command(velocity_enu):
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    message = protocol.velocity_setpoint(sender, 1.0, 1, 1, frames.enu_to_ned(velocity_enu))
    decoded = mavlink.MAVLink(None).decode(bytearray(message.pack(sender)))
    assert protocol.is_velocity_setpoint(decoded.type_mask, decoded.coordinate_frame)
    wire_enu = frames.ned_to_enu([decoded.vx, decoded.vy, decoded.vz])
    np.testing.assert_allclose(wire_enu, velocity_enu, rtol=1e-6, atol=1e-6)  # float32 fields


PLANNER = MpcPlanner(MpcConfig())
HORIZON = PLANNER.config.horizon_steps
V_MAX = np.asarray(PLANNER.config.max_velocity_m_s)


@st.composite
def planning_instances(draw):
    """Return a random state, goal and set of obstacle predictions, some of them overlapping."""
    coordinate = st.floats(-30.0, 30.0)
    position = np.array(draw(st.lists(coordinate, min_size=3, max_size=3)))
    velocity = np.array(draw(st.lists(st.floats(-6.0, 6.0), min_size=3, max_size=3)))
    goal = np.array(draw(st.lists(st.floats(-60.0, 60.0), min_size=3, max_size=3)))
    obstacles = []
    for _ in range(draw(st.integers(0, 6))):
        start = position + np.array(draw(st.lists(st.floats(-4.0, 4.0), min_size=3,
                                                  max_size=3)))
        drift = np.array(draw(st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3)))
        steps = np.arange(HORIZON + 1)[:, None] * PLANNER.config.ts
        obstacles.append(ObstaclePrediction(start + drift * steps,
                                            draw(st.floats(0.05, 2.0))))
    return np.concatenate([position, velocity]), goal, obstacles


@settings(max_examples=60, deadline=None)
@given(instance=planning_instances())
def test_every_mpc_command_is_finite_and_within_the_velocity_bounds(instance):
    state, goal, obstacles = instance
    PLANNER.reset()
    plan = PLANNER.plan(state, goal, obstacles)
    assert plan.command.shape == (3,)
    assert np.all(np.isfinite(plan.command))
    assert np.all(np.abs(plan.command) <= V_MAX + 1e-6), (plan.command, plan.status)
    assert np.all(np.isfinite(plan.inputs))
    assert np.all(np.abs(plan.inputs) <= V_MAX + 1e-6)


SPACING_M = 8.0  # obstacle start cells: far apart, so only the order can confuse association


@st.composite
def crossing_scenes(draw):
    """Return the true centres (scans, K, 3) of K well-separated movers and per-scan orders."""
    count = draw(st.integers(1, 6))
    cells = draw(st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=count,
                          max_size=count, unique=True))
    jitter = st.floats(-0.5, 0.5)
    starts = np.array([[SPACING_M * i + draw(jitter), SPACING_M * j + draw(jitter),
                        2.0 + draw(jitter)] for i, j in cells])
    velocities = np.array([[draw(st.floats(-1.0, 1.0)) for _ in range(3)]
                           for _ in range(count)])
    scans = draw(st.integers(4, 12))
    ts = TrackerConfig().ts
    times = np.arange(scans) * ts
    centres = starts[None, :, :] + times[:, None, None] * velocities[None, :, :]
    orders = [draw(st.permutations(range(count))) for _ in range(scans)]
    return times, centres, orders


def _ids_per_mover(times, centres, orders):
    """Track the scene with the detections of each scan in the given order."""
    tracker = Tracker()
    ids = []
    for t, scan, order in zip(times, centres, orders):
        shuffled = scan[list(order)]
        tracks = tracker.update(float(t) + 1.0, Detections(shuffled, np.full(len(order), 0.4)))
        positions = np.array([track.position for track in tracks])
        assume(len(tracks) == len(order))
        nearest = [int(np.argmin(np.linalg.norm(positions - centre, axis=1)))
                   for centre in scan]
        ids.append([tracks[index].track_id for index in nearest])
    return np.array(ids)


@settings(max_examples=40, deadline=None)
@given(scene=crossing_scenes())
def test_tracker_ids_are_stable_under_permuted_detections(scene):
    times, centres, orders = scene
    ids = _ids_per_mover(times, centres, orders)
    # Every mover keeps its first id through every scan, whatever the detections' order.
    assert np.all(ids == ids[0]), ids
    assert len(set(ids[0])) == centres.shape[1]
    # The same scene in detection order gives the same grouping of scans into tracks.
    in_order = _ids_per_mover(times, centres, [range(centres.shape[1])] * len(times))
    relabel = dict(zip(in_order[0], ids[0]))
    assert np.array_equal(np.vectorize(relabel.get)(in_order), ids)
