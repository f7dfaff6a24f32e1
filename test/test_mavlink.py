"""
koopman_nav.mavlink: frames, protocol, config, and the bridge flying the PX4-like test vehicle.

The bridge and the fake vehicle talk real MAVLink 2 over UDP on 127.0.0.1 (free ports, so runs
can be parallel), but both are stepped on one simulated clock: every test is deterministic up
to loopback delivery, bounded in simulated time, and never sleeps.
"""

import math
import socket

from koopman_nav.mavlink import BridgeConfig, BridgeState, frames, MavlinkBridge
from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.fake_vehicle import FakeVehicle, FakeVehicleConfig, IDEAL
from koopman_nav.mavlink.protocol import mavlink, Px4AutoSubMode, Px4MainMode
import numpy as np
import pytest

DT_S = 0.01  # [s] simulated step of the bridge and the vehicle
MISSION_TO_TRACKING = ['waiting_for_heartbeat', 'streaming', 'offboard', 'arming', 'takeoff',
                       'tracking']


class ListLogger:
    """Collects (level, text) as the bridge logs them."""

    def __init__(self):
        self.records = []

    def info(self, text):
        self.records.append(('info', text))

    def warning(self, text):
        self.records.append(('warning', text))

    def error(self, text):
        self.records.append(('error', text))

    def texts(self, level=None):
        return [text for lvl, text in self.records if level is None or lvl == level]


def free_udp_port():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def ideal(**options):
    """Return a FakeVehicleConfig without PX4's imperfections (for tests of the protocol alone)."""
    return FakeVehicleConfig(**{**IDEAL, **options})


class Flight:
    """
    A bridge and a fake vehicle on 127.0.0.1, stepped together on a simulated clock.

    The vehicle is :func:`ideal` unless a config is given.
    """

    def __init__(self, vehicle_config=None, **bridge_options):
        port = free_udp_port()
        self.log = ListLogger()
        self.bridge = MavlinkBridge(BridgeConfig(connection=f'udpin:127.0.0.1:{port}',
                                                 **bridge_options), logger=self.log)
        options = dict(vars(vehicle_config or ideal()), remote_port=port)
        self.vehicle = FakeVehicle(FakeVehicleConfig(**options))
        self.t = 0.0
        self.states = []

    def step(self, bridge=True):
        if bridge:
            state = self.bridge.update(self.t).value
            if not self.states or self.states[-1] != state:
                self.states.append(state)
        self.vehicle.step(self.t)
        self.t += DT_S

    def run_until(self, condition, max_s, what, command=None, bridge=True):
        """Step until ``condition()``; ``command(flight)`` runs before each step."""
        deadline = self.t + max_s
        while not condition():
            assert self.t < deadline, f'{what} not within {max_s} s (states {self.states})'
            if command is not None:
                command(self)
            self.step(bridge)
        return self.t

    def until_state(self, state, max_s=20.0, command=None):
        return self.run_until(lambda: self.bridge.state == BridgeState(state), max_s,
                              f'state {state}', command)

    def close(self):
        self.bridge.close()
        self.vehicle.close()


@pytest.fixture
def flights():
    made = []

    def make(vehicle_config=None, **bridge_options):
        made.append(Flight(vehicle_config, **bridge_options))
        return made[-1]

    yield make
    for flight in made:
        flight.close()


# --- frames -------------------------------------------------------------------------------

def test_enu_ned_swap_axes_and_round_trip(rng):
    assert np.allclose(frames.ned_to_enu([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    assert np.allclose(frames.enu_to_ned([2.0, 1.0, -3.0]), [1.0, 2.0, 3.0])
    north_up_ned = [0.0, 0.0, -5.0]  # 5 m above the origin
    assert np.allclose(frames.ned_to_enu(north_up_ned), [0.0, 0.0, 5.0])
    vectors = rng.normal(size=(50, 3))
    assert np.allclose(frames.enu_to_ned(frames.ned_to_enu(vectors)), vectors)
    with pytest.raises(ValueError, match='shape'):
        frames.ned_to_enu([1.0, 2.0])


def test_yaw_conventions_and_round_trip(rng):
    assert math.isclose(frames.yaw_ned_to_enu(0.0), math.pi / 2)  # north
    assert math.isclose(frames.yaw_ned_to_enu(math.pi / 2), 0.0, abs_tol=1e-12)  # east
    assert math.isclose(frames.yaw_enu_to_ned(math.pi / 2), 0.0, abs_tol=1e-12)
    for yaw in rng.uniform(-math.pi, math.pi, 50):
        back = frames.yaw_enu_to_ned(frames.yaw_ned_to_enu(yaw))
        assert math.isclose(frames.wrap_angle(back - yaw), 0.0, abs_tol=1e-9)


def test_attitude_quaternions_match_the_frame_change(rng):
    # Facing north, level: in ENU the body x axis points along +y, a +90 deg yaw.
    q = frames.euler_ned_frd_to_quaternion_enu_flu(0.0, 0.0, 0.0)
    assert np.allclose(q, [0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)])
    r = frames.quaternion_xyzw_to_matrix(q)
    assert np.allclose(r @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])  # forward is north
    assert np.allclose(r @ [0.0, 0.0, 1.0], [0.0, 0.0, 1.0])  # body up is up
    for roll, pitch, yaw in zip(rng.uniform(-1.2, 1.2, 30), rng.uniform(-1.2, 1.2, 30),
                                rng.uniform(-math.pi, math.pi, 30)):
        q = frames.euler_ned_frd_to_quaternion_enu_flu(roll, pitch, yaw)
        assert math.isclose(np.linalg.norm(q), 1.0)
        back = frames.quaternion_enu_flu_to_euler_ned_frd(q)
        assert np.allclose(back, (roll, pitch, yaw), atol=1e-9)
        # The ENU yaw of the FLU body is pi/2 - the NED yaw (roll and pitch aside).
        level = frames.euler_ned_frd_to_quaternion_enu_flu(0.0, 0.0, yaw)
        heading = frames.quaternion_xyzw_to_matrix(level) @ [1.0, 0.0, 0.0]
        assert math.isclose(frames.wrap_angle(math.atan2(heading[1], heading[0])
                                              - frames.yaw_ned_to_enu(yaw)), 0.0,
                            abs_tol=1e-9)
        # A MAVLink (w, x, y, z) quaternion of the same attitude gives the same ROS one.
        x, y, z, w = frames.matrix_to_quaternion_xyzw(frames._euler_zyx_matrix(roll, pitch, yaw))
        assert np.allclose(frames.mavlink_quaternion_to_enu_flu([w, x, y, z]), q)


# --- protocol and config ------------------------------------------------------------------

def test_velocity_type_mask_ignores_everything_but_velocity():
    assert proto.VELOCITY_ONLY_TYPE_MASK == 3527 == 0b0000_1101_1100_0111
    assert proto.VELOCITY_ONLY_TYPE_MASK & proto.VELOCITY_IGNORE == 0
    assert proto.is_velocity_setpoint(proto.VELOCITY_ONLY_TYPE_MASK, mavlink.MAV_FRAME_LOCAL_NED)
    assert not proto.is_velocity_setpoint(proto.VELOCITY_ONLY_TYPE_MASK,
                                          mavlink.MAV_FRAME_BODY_NED)
    one_velocity_ignored = (proto.VELOCITY_ONLY_TYPE_MASK
                            | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    assert not proto.is_velocity_setpoint(one_velocity_ignored, mavlink.MAV_FRAME_LOCAL_NED)
    with_position = proto.VELOCITY_ONLY_TYPE_MASK & ~proto.POSITION_IGNORE
    assert not proto.is_velocity_setpoint(with_position, mavlink.MAV_FRAME_LOCAL_NED)


def test_px4_custom_mode_encoding():
    offboard = proto.encode_px4_custom_mode(Px4MainMode.OFFBOARD)
    assert offboard == 6 << 16
    assert proto.decode_px4_custom_mode(offboard) == (6, 0)
    land = proto.encode_px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
    assert land == (4 << 16) | (6 << 24)
    assert proto.decode_px4_custom_mode(land) == (4, 6)
    assert proto.mode_name(land) == 'AUTO.LAND' and proto.mode_name(offboard) == 'OFFBOARD'
    assert proto.set_mode_params(Px4MainMode.OFFBOARD) == (1.0, 6.0, 0.0)


def test_setpoint_is_a_mavlink2_velocity_in_local_ned():
    sender = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    message = proto.velocity_setpoint(sender, 2.5, 1, 1, [1.0, -2.0, -0.5])
    packet = message.pack(sender)
    assert packet[0] == mavlink.PROTOCOL_MARKER_V2
    (parsed,) = mavlink.MAVLink(None).parse_buffer(packet)
    assert parsed.get_type() == 'SET_POSITION_TARGET_LOCAL_NED'
    assert parsed.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert parsed.type_mask == proto.VELOCITY_ONLY_TYPE_MASK and parsed.time_boot_ms == 2500
    assert np.allclose([parsed.vx, parsed.vy, parsed.vz], [1.0, -2.0, -0.5])
    assert parsed.get_srcSystem() == 255 and parsed.get_srcComponent() == 190
    with pytest.raises(ValueError, match='finite'):
        proto.velocity_setpoint(sender, 0.0, 1, 1, [np.nan, 0.0, 0.0])


def test_config_validates_and_reads_parameters():
    config = BridgeConfig()
    assert config.connection == 'udpin:127.0.0.1:14540' and config.setpoint_rate_hz == 20.0
    assert config.component_id == mavlink.MAV_COMP_ID_MISSIONPLANNER
    assert math.isclose(config.setpoint_period_s, 0.05)
    built = BridgeConfig.from_parameters({'bridge.max_velocity_m_s': [1.0, 1.0, 0.5],
                                          'bridge.command_retries': 1})
    assert built.max_velocity_m_s == (1.0, 1.0, 0.5) and built.command_retries == 1
    for bad in ({'connection': 'http://x'}, {'system_id': 0}, {'system_id': 256},
                {'setpoint_rate_hz': 0.0}, {'command_timeout_s': -1.0},
                {'max_velocity_m_s': (1.0, 1.0)}, {'land_at_goal': 1},
                {'command_retries': 1.5}):
        with pytest.raises(ValueError):
            BridgeConfig(**bad)
    with pytest.raises(ValueError, match='unknown'):
        BridgeConfig.from_parameters({'bridge.no_such_option': 1})


# --- the fake vehicle on its own ----------------------------------------------------------

def test_fake_vehicle_ignores_wrong_masks_and_frames():
    vehicle = FakeVehicle()
    sender_socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        class File:
            def write(self, buf):
                sender_socket.sendto(buf, ('127.0.0.1', vehicle.port))

        sender = mavlink.MAVLink(File(), srcSystem=255, srcComponent=190)
        good = proto.velocity_setpoint(sender, 0.0, 1, 1, [1.0, 0.0, 0.0])
        sender.send(good)
        for frame, mask in ((mavlink.MAV_FRAME_BODY_NED, proto.VELOCITY_ONLY_TYPE_MASK),
                            (mavlink.MAV_FRAME_LOCAL_NED, 4067),  # vx vy + z (mavros #1074)
                            (mavlink.MAV_FRAME_LOCAL_NED,
                             proto.VELOCITY_ONLY_TYPE_MASK & ~proto.POSITION_IGNORE)):
            sender.send(sender.set_position_target_local_ned_encode(
                0, 1, 1, frame, mask, 0.0, 0.0, 0.0, 5.0, 5.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        deadline_steps = 100
        for step in range(deadline_steps):
            vehicle.step(step * DT_S)
            if vehicle.accepted_setpoints + vehicle.ignored_setpoints == 4:
                break
        assert vehicle.accepted_setpoints == 1 and vehicle.ignored_setpoints == 3
        assert np.allclose(vehicle.setpoint_ned, [1.0, 0.0, 0.0])
    finally:
        sender_socket.close()
        vehicle.close()


# --- the bridge flying the fake vehicle ---------------------------------------------------

def toward(goal, gain=1.0, speed=1.0):
    """Return a command(flight) that steers the bridge toward ``goal`` (ENU), as the MPC would."""
    def command(flight):
        if flight.bridge.uav_state is not None:
            error = np.asarray(goal) - flight.bridge.uav_state.position_enu
            flight.bridge.set_velocity_command(np.clip(gain * error, -speed, speed), flight.t)
    return command


def test_mission_reaches_tracking_follows_the_command_and_lands_at_the_goal(flights):
    flight = flights(land_at_goal=True, hover_before_land_s=1.0)
    goal = np.array([3.0, 1.0, 2.0])
    flight.bridge.set_goal(goal)
    t_tracking = flight.until_state('tracking')
    assert flight.states == MISSION_TO_TRACKING
    z = flight.bridge.uav_state.position_enu[2]
    config = flight.bridge.config
    assert z >= config.takeoff_altitude_m - config.takeoff_tolerance_m
    assert flight.vehicle.armed and flight.vehicle.in_mode(Px4MainMode.OFFBOARD)
    # The ENU command +x (east) is NED +y on the vehicle.
    start_ned = flight.vehicle.position_ned.copy()
    flight.run_until(lambda: flight.t > t_tracking + 2.0, 3.0, 'two seconds east',
                     command=lambda f: f.bridge.set_velocity_command([1.0, 0.0, 0.0], f.t))
    moved = flight.vehicle.position_ned - start_ned
    assert moved[1] > 1.0 and abs(moved[0]) < 0.05
    # the end of the climb: 1 m/s decaying at K = 1.8 1/s still rises 1/K = 0.56 m
    assert abs(moved[2]) < 0.6
    assert np.allclose(flight.bridge.uav_state.velocity_enu, [1.0, 0.0, 0.0], atol=0.15)
    assert np.allclose(flight.vehicle.setpoint_ned, [0.0, 1.0, 0.0])
    flight.until_state('hover', command=toward(goal))
    assert (np.linalg.norm(flight.bridge.uav_state.position_enu - goal)
            <= flight.bridge.config.goal_tolerance_m)
    flight.until_state('landed')
    assert flight.states == MISSION_TO_TRACKING + ['hover', 'landing', 'landed']
    assert flight.vehicle.position_ned[2] == 0.0
    flight.run_until(lambda: not flight.vehicle.armed, 3.0, 'PX4 disarming after touch-down')
    # every transition was logged exactly once
    transitions = [text for text in flight.log.texts('info') if ' -> ' in text]
    assert [text.split(':')[0] for text in transitions] == [
        f'{a} -> {b}' for a, b in zip(flight.states, flight.states[1:])]
    assert flight.vehicle.wire_markers == {mavlink.PROTOCOL_MARKER_V2}  # MAVLink 2 only
    # our heartbeat at 1 Hz, the setpoints at 20 Hz
    assert abs(flight.vehicle.heartbeats_received - flight.t) <= 2.0
    assert flight.vehicle.accepted_setpoints > 0.9 * 20.0 * (flight.t - 2.0)


def test_a_stopped_command_stream_gives_hold_setpoints_within_the_watchdog_time(flights):
    flight = flights()
    flight.until_state('tracking')
    flight.run_until(lambda: np.allclose(flight.vehicle.setpoint_ned, [2.0, 0.0, 0.0]), 1.0,
                     'the command at the vehicle',
                     command=lambda f: f.bridge.set_velocity_command([0.0, 2.0, 0.0], f.t))
    stopped = flight.t  # the MPC stops here
    flight.run_until(lambda: flight.vehicle.setpoint_kind == 'position', 2.0,
                     'position hold setpoints')
    # the hold is where the vehicle was when the watchdog engaged (it then brakes back to it)
    held = frames.ned_to_enu(flight.vehicle.setpoint_ned)
    assert np.linalg.norm(held - flight.bridge.uav_state.position_enu) < 0.2
    watchdog = flight.bridge.config.command_timeout_s
    assert flight.t - stopped <= watchdog + flight.bridge.config.setpoint_period_s + 2 * DT_S
    assert flight.t - stopped >= watchdog - DT_S
    assert any('watchdog' in text for text in flight.log.texts('warning'))
    assert flight.bridge.state == BridgeState.TRACKING  # still ours, and in OFFBOARD
    flight.run_until(lambda: flight.t > stopped + 6.0, 7.0, 'a hold longer than COM_OF_LOSS_T')
    assert flight.vehicle.in_mode(Px4MainMode.OFFBOARD)  # the stream kept PX4 in OFFBOARD
    assert np.allclose(frames.ned_to_enu(flight.vehicle.setpoint_ned), held)  # one hold point
    assert np.linalg.norm(frames.ned_to_enu(flight.vehicle.position_ned) - held) < 0.1
    flight.run_until(lambda: np.allclose(flight.vehicle.setpoint_ned, [0.0, -1.0, 0.0]), 1.0,
                     'commands again',
                     command=lambda f: f.bridge.set_velocity_command([-1.0, 0.0, 0.0], f.t))
    assert any('fresh again' in text for text in flight.log.texts('info'))


def test_a_rejected_arm_is_retried_then_reported(flights):
    flight = flights(ideal(arm_rejections=1000), command_retries=2)
    flight.until_state('failed')
    arms = [c for c in flight.vehicle.commands if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arms) == 3  # the first request and two retries
    assert flight.vehicle.acks[-1] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                       mavlink.MAV_RESULT_DENIED)
    assert 'arm failed after 3 attempts' in flight.bridge.failure
    assert 'MAV_RESULT_DENIED' in flight.bridge.failure
    assert flight.states[-2:] == ['arming', 'failed']
    assert any('refused' in text for text in flight.log.texts('warning'))
    assert any('Arming denied' in text for text in flight.log.texts('warning'))  # STATUSTEXT
    assert not flight.vehicle.armed


def test_one_rejected_arm_is_retried_and_the_mission_goes_on(flights):
    flight = flights(ideal(arm_rejections=1))
    flight.until_state('tracking')
    arms = [c for c in flight.vehicle.commands if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    assert len(arms) == 2 and flight.vehicle.armed


def test_offboard_is_refused_before_a_second_of_stream_and_retried(flights):
    # PX4's documented rule (real v1.14.3 accepts OFFBOARD without a stream; see below)
    flight = flights(ideal(offboard_requires_stream=True), offboard_warmup_s=0.0,
                     ack_timeout_s=0.5)
    flight.until_state('arming')
    results = [result for command, result in flight.vehicle.acks
               if command == mavlink.MAV_CMD_DO_SET_MODE]
    assert results[0] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert results[-1] == mavlink.MAV_RESULT_ACCEPTED
    assert flight.vehicle.in_mode(Px4MainMode.OFFBOARD)


def test_an_accepted_but_unconfirmed_offboard_switch_is_sent_again(flights):
    flight = flights(offboard_warmup_s=0.0, mode_confirm_timeout_s=1.5)
    real_set_mode = flight.vehicle._set_mode
    lies = []

    def ack_without_switching(main, sub=0):  # the first request: ACCEPTED, mode unchanged
        if not lies:
            lies.append((main, sub))
            return
        real_set_mode(main, sub)

    flight.vehicle._set_mode = ack_without_switching
    flight.until_state('arming')
    set_modes = [c for c in flight.vehicle.commands if c[0] == mavlink.MAV_CMD_DO_SET_MODE]
    assert len(set_modes) >= 2  # the first ACK lied: only the heartbeat is believed
    assert all(result == mavlink.MAV_RESULT_ACCEPTED for command, result in flight.vehicle.acks
               if command == mavlink.MAV_CMD_DO_SET_MODE)
    assert any('did not confirm' in text for text in flight.log.texts('warning'))
    assert flight.vehicle.in_mode(Px4MainMode.OFFBOARD)


def test_the_standalone_fake_vehicle_runs_and_stops(capsys):
    from koopman_nav.mavlink import fake_vehicle

    fake_vehicle.main(['--local-port', '0', '--remote-port', str(free_udp_port()),
                       '--duration', '0.3'])
    assert 'AUTO.LOITER' in capsys.readouterr().out


def test_a_lost_link_is_detected(flights):
    flight = flights(heartbeat_timeout_s=2.0)
    flight.until_state('streaming')
    flight.vehicle.mute()
    muted = flight.t
    flight.until_state('link_lost', max_s=5.0)
    assert 2.0 - DT_S <= flight.t - muted <= 2.0 + 1.0 + 2 * DT_S  # plus one heartbeat period
    assert any('no vehicle heartbeat' in text for text in flight.log.texts('error'))


def test_a_stalled_bridge_makes_the_vehicle_failsafe_and_the_bridge_fail(flights):
    flight = flights()
    flight.until_state('tracking')
    stalled = flight.t
    flight.run_until(lambda: not flight.vehicle.in_mode(Px4MainMode.OFFBOARD), 2.0,
                     'the offboard-loss failsafe', bridge=False)
    # COM_OF_LOSS_T after the last setpoint, sent at most one stream period before the stall
    assert flight.t - stalled >= 1.0 - flight.bridge.config.setpoint_period_s - DT_S
    assert 'Failsafe activated' in flight.vehicle.statustexts
    assert flight.vehicle.failsafe
    # stalled past the next heartbeat, which shows POSCTL (PX4 sends it at 1 Hz)
    flight.run_until(lambda: flight.t > stalled + 2.2, 3.0, 'a heartbeat in POSCTL', bridge=False)
    assert flight.vehicle.velocity_ned[2] > 0.5  # descending (NED z down)
    flight.until_state('failed', max_s=1.0)
    assert 'left OFFBOARD' in flight.bridge.failure and 'POSCTL' in flight.bridge.failure
    # as on SITL, the resumed stream takes PX4 back into OFFBOARD: the bridge's hold keeps it
    flight.run_until(lambda: flight.vehicle.in_mode(Px4MainMode.OFFBOARD), 1.0, 'OFFBOARD again')
    assert flight.vehicle.setpoint_kind == 'position'
    held = flight.t
    flight.run_until(lambda: flight.t > held + 3.0, 4.0, 'three seconds of hold')
    assert abs(flight.vehicle.velocity_ned[2]) < 0.2 and not flight.vehicle.failsafe


def test_no_vehicle_keeps_waiting_and_a_failing_connection_is_retried():
    log = ListLogger()
    attempts = []

    def refuse(config):
        attempts.append(config.connection)
        raise OSError('port in use')

    bridge = MavlinkBridge(BridgeConfig(), logger=log, connect=refuse)
    for step in range(350):
        assert bridge.update(step * DT_S) == BridgeState.WAITING_FOR_HEARTBEAT
    assert len(attempts) == 4  # every heartbeat period (1 s) over 3.5 s
    assert len(log.texts('error')) == 1  # said once
    quiet = MavlinkBridge(BridgeConfig(connection=f'udpin:127.0.0.1:{free_udp_port()}'),
                          logger=ListLogger())
    try:
        for step in range(200):
            assert quiet.update(step * DT_S) == BridgeState.WAITING_FOR_HEARTBEAT
        assert quiet.take_uav_state() is None and quiet.last_setpoint is None
    finally:
        quiet.close()


def test_udpout_connects_to_a_vehicle_that_waits_to_be_talked_to():
    log = ListLogger()
    vehicle = FakeVehicle(ideal(remote_port=free_udp_port()))  # nobody there
    bridge = MavlinkBridge(BridgeConfig(connection=f'udpout:127.0.0.1:{vehicle.port}'),
                           logger=log)
    try:
        t = 0.0
        while bridge.state != BridgeState.STREAMING:
            assert t < 5.0, 'no heartbeat through udpout'
            bridge.update(t)
            vehicle.step(t)
            t += DT_S
        assert vehicle.heartbeats_received >= 1
    finally:
        bridge.close()
        vehicle.close()


def test_a_new_command_goes_out_at_the_next_update(flights):
    flight = flights()
    flight.until_state('tracking')
    flight.step()  # one update after the hand-over, so the stream's next tick is ahead
    flight.bridge.set_velocity_command([0.5, 0.0, 0.0], flight.t)
    flight.step()
    flight.step()  # the vehicle reads what the update sent
    assert np.allclose(flight.vehicle.setpoint_ned, [0.0, 0.5, 0.0])


def test_commands_are_bounded_and_checked(flights):
    flight = flights(max_velocity_m_s=(1.0, 1.0, 0.5))
    flight.until_state('tracking')
    flight.run_until(lambda: np.allclose(flight.vehicle.setpoint_ned, [1.0, -1.0, 0.5]), 1.0,
                     'the bounded command',
                     command=lambda f: f.bridge.set_velocity_command([-5.0, 5.0, -5.0], f.t))
    for bad in ([np.nan, 0.0, 0.0], [1.0, 2.0]):
        with pytest.raises(ValueError):
            flight.bridge.set_velocity_command(bad, flight.t)
    with pytest.raises(ValueError):
        flight.bridge.set_goal([0.0, np.inf, 0.0])


def test_telemetry_is_in_the_map_frame_with_the_local_origin(flights):
    origin = (5.0, -3.0, 0.5)
    flight = flights(ideal(yaw_ned_rad=math.pi / 2), local_origin_m=origin)
    flight.until_state('tracking')
    state = flight.bridge.uav_state
    assert np.allclose(state.position_enu,
                       frames.ned_to_enu(flight.vehicle.position_ned) + origin, atol=0.05)
    # the take-off altitude is in map: 2 m in map is 1.5 m above PX4's local origin
    config = flight.bridge.config
    assert abs(state.position_enu[2] - config.takeoff_altitude_m) <= config.takeoff_tolerance_m
    assert abs(flight.vehicle.position_ned[2] + config.takeoff_altitude_m - origin[2]) < 0.25
    # Facing east (NED yaw pi/2) is ENU yaw 0: the identity orientation.
    assert np.allclose(state.orientation_xyzw, [0.0, 0.0, 0.0, 1.0], atol=1e-6)  # float32
    assert flight.bridge.take_uav_state() is state and flight.bridge.take_uav_state() is None


def test_hover_holds_through_a_small_offset_and_tracks_a_goal_moved_far(flights):
    flight = flights()
    goal = np.array([2.0, 0.0, 2.0])
    flight.bridge.set_goal(goal)
    flight.until_state('tracking')
    flight.until_state('hover', command=toward(goal))
    tolerance = flight.bridge.config.goal_tolerance_m
    # 1.5 tolerances away: beyond the tolerance but inside the hover's hysteresis, it hovers on.
    here = flight.bridge.uav_state.position_enu.copy()
    flight.bridge.set_goal(here + [0.0, 1.5 * tolerance, 0.0])
    start = flight.t
    flight.run_until(lambda: flight.t > start + 1.0, 2.0, 'a second of hover')
    assert flight.bridge.state == BridgeState.HOVER
    flight.bridge.set_goal(goal + [3.0, 0.0, 0.0])
    flight.until_state('tracking', max_s=1.0)
    assert any('away from the goal' in text for text in flight.log.texts('info'))


# --- the fake vehicle against real PX4 v1.14.3 SITL (docs/px4.md), and the bridge with it ---


class RawClient:
    """A bare pymavlink peer of the fake vehicle: sends exactly what a test says."""

    def __init__(self, vehicle):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(('127.0.0.1', 0))
        self.sock.setblocking(False)
        self.vehicle = vehicle

        class Out:
            def write(inner, buf):
                self.sock.sendto(buf, ('127.0.0.1', vehicle.port))

        self.mav = mavlink.MAVLink(Out(), srcSystem=255, srcComponent=190)

    def acks(self):
        received = []
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return received
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == 'COMMAND_ACK':
                    received.append((msg.command, msg.result))

    def command(self, command, *params):
        self.mav.send(proto.command_long(self.mav, 1, 1, command, params))

    def velocity(self, t, velocity_ned):
        self.mav.send(proto.velocity_setpoint(self.mav, t, 1, 1, velocity_ned))

    def close(self):
        self.sock.close()


def run_vehicle(vehicle, t, until_s, each=None):
    while t < until_s:
        if each is not None:
            each(t)
        vehicle.step(t)
        t += DT_S
    return t


def test_like_px4_offboard_is_acked_without_a_stream_and_arming_is_the_gate():
    vehicle = FakeVehicle(ideal(remote_port=free_udp_port()))
    client = RawClient(vehicle)
    try:
        t = run_vehicle(vehicle, 0.0, 0.1)
        client.command(mavlink.MAV_CMD_DO_SET_MODE, *proto.set_mode_params(Px4MainMode.OFFBOARD))
        t = run_vehicle(vehicle, t, t + 0.1)
        assert vehicle.acks[-1] == (mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_ACCEPTED)
        assert vehicle.in_mode(Px4MainMode.OFFBOARD) and not vehicle.armed
        t = run_vehicle(vehicle, t, t + 2.0)  # no stream, disarmed: no failsafe, still OFFBOARD
        assert vehicle.in_mode(Px4MainMode.OFFBOARD) and not vehicle.failsafe
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *proto.ARM)
        t = run_vehicle(vehicle, t, t + 0.1)
        assert vehicle.acks[-1] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
        t = run_vehicle(vehicle, t, t + 1.5, each=lambda now: client.velocity(now, [0, 0, 0]))
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *proto.ARM)
        run_vehicle(vehicle, t, t + 0.1, each=lambda now: client.velocity(now, [0, 0, 0]))
        assert vehicle.acks[-1] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                                    mavlink.MAV_RESULT_ACCEPTED) and vehicle.armed
    finally:
        client.close()
        vehicle.close()


def test_like_px4_arming_after_boot_is_retried_with_backoff_until_ready(flights):
    flight = flights(FakeVehicleConfig(arming_ready_after_s=12.0), arm_retry_max_s=2.0)
    flight.until_state('tracking', max_s=30.0)
    arms = [c for c in flight.vehicle.commands if c[0] == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
    refusals = [r for c, r in flight.vehicle.acks if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM
                and r == mavlink.MAV_RESULT_TEMPORARILY_REJECTED]
    # more refusals than command_retries allow, with pauses of 1, 2, 2 ... s (not every ACK)
    assert len(refusals) > flight.bridge.config.command_retries + 1
    assert len(arms) == len(refusals) + 1 and len(arms) <= 8
    logged = [text for text in flight.log.texts('warning') if 'TEMPORARILY_REJECTED' in text]
    assert len(logged) == len(refusals) and 'retrying in' in logged[-1]
    assert ('PX4 gave no reason' in logged[0] or 'unhealthy' in logged[0]
            or 'STATUSTEXT' in logged[0])


def test_arming_refused_past_arm_timeout_fails_with_the_reason(flights):
    flight = flights(FakeVehicleConfig(arming_ready_after_s=100.0), arm_timeout_s=5.0)
    flight.until_state('failed', max_s=15.0)
    assert 'TEMPORARILY_REJECTED' in flight.bridge.failure
    assert flight.t < 5.0 + 2 * 4.0 + 3.0  # boot, the timeout, at most one long pause


@pytest.mark.integration
def test_like_px4_velocity_tracking_is_loose_and_zero_velocity_drifts():
    flight = Flight(FakeVehicleConfig(arming_ready_after_s=0.0, seed=3),
                    hold_below_speed_m_s=1e-9)
    try:
        flight.until_state('tracking')
        flight.run_until(lambda: False if flight.t < 60.0 else True, 60.0, 'steady velocity',
                         command=lambda f: f.bridge.set_velocity_command([2.0, 0.0, 0.0], f.t))
        ratio = flight.vehicle.velocity_ned[1] / 2.0
        assert 0.76 <= ratio <= 0.88  # SITL: 77-88 %
        start = flight.vehicle.position_ned.copy()
        stop = flight.t + 40.0
        flight.run_until(lambda: flight.t > stop, 41.0, '40 s of zero velocity',
                         command=lambda f: f.bridge.set_velocity_command([1e-6, 0, 0], f.t))
        drift = np.linalg.norm((flight.vehicle.position_ned - start)[:2])
        assert drift > 1.5  # SITL: 3-9 m in 40 s
    finally:
        flight.close()


def test_the_planners_zero_command_is_a_position_hold_that_does_not_drift(flights):
    flight = flights(FakeVehicleConfig(arming_ready_after_s=0.0, seed=3))
    flight.until_state('tracking')
    flight.run_until(lambda: flight.t > 20.0, 20.0, 'flying east',
                     command=lambda f: f.bridge.set_velocity_command([1.0, 0.0, 0.0], f.t))
    flight.run_until(lambda: flight.vehicle.setpoint_kind == 'position', 1.0, 'the hold',
                     command=lambda f: f.bridge.set_velocity_command([0.0, 0.0, 0.0], f.t))
    held = frames.ned_to_enu(flight.vehicle.setpoint_ned)
    stop = flight.t + 40.0
    flight.run_until(lambda: flight.t > stop, 41.0, '40 s of hold',
                     command=lambda f: f.bridge.set_velocity_command([0.0, 0.0, 0.0], f.t))
    assert np.allclose(frames.ned_to_enu(flight.vehicle.setpoint_ned), held)
    assert np.linalg.norm(flight.bridge.uav_state.position_enu - held) < 0.3


def test_like_px4_the_ground_estimate_wanders_and_take_off_goes_to_the_map_altitude(flights):
    flight = flights(FakeVehicleConfig(arming_ready_after_s=0.0, seed=5,
                                       estimate_error_std_m=0.6), offboard_warmup_s=20.0)
    readings = []
    flight.run_until(lambda: flight.t > 20.0, 21.0, 'twenty seconds on the ground',
                     command=lambda f: readings.append(f.vehicle.position_ned[2]))
    assert np.ptp(readings) > 0.3 and flight.vehicle.true_position_ned[2] == 0.0
    flight.until_state('tracking', max_s=20.0)
    z = flight.bridge.uav_state.position_enu[2]
    assert abs(z - flight.bridge.config.takeoff_altitude_m) <= 0.25  # in map, not from arming
    assert any('armed at' in text for text in flight.log.texts('info'))


def test_like_px4_failsafe_descends_lands_and_disarms(flights):
    flight = flights()
    flight.until_state('tracking')
    stalled = flight.t
    flight.run_until(lambda: flight.vehicle.failsafe, 2.0, 'failsafe', bridge=False)
    flight.run_until(lambda: flight.t > stalled + 2.5, 3.0, 'descent', bridge=False)
    assert flight.vehicle.velocity_ned[2] == pytest.approx(0.7, abs=0.05)
    flight.run_until(lambda: not flight.vehicle.armed, 10.0, 'landing', bridge=False)
    assert 'Disarmed by landing' in flight.vehicle.statustexts
    assert flight.vehicle.true_position_ned[2] == 0.0


def test_like_px4_statustext_reaches_only_a_ground_station(flights):
    vehicle = FakeVehicle(ideal(remote_port=free_udp_port(), arm_rejections=5))
    client = RawClient(vehicle)  # sends no heartbeat
    try:
        run_vehicle(vehicle, 0.0, 0.1)
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *proto.ARM)
        run_vehicle(vehicle, 0.1, 0.3)
        assert 'Arming denied' in vehicle.statustexts and not vehicle._gcs_heard
    finally:
        client.close()
        vehicle.close()
    flight = flights(ideal(arm_rejections=1))  # the bridge announces itself as a GCS
    flight.until_state('tracking')
    assert any('Arming denied' in text for text in flight.log.texts('warning'))


def test_like_px4_armed_on_the_ground_it_disarms_after_com_disarm_prflt():
    vehicle = FakeVehicle(ideal(remote_port=free_udp_port()))
    client = RawClient(vehicle)
    try:
        stream = lambda now: client.velocity(now, [0, 0, 0])  # noqa: E731
        t = run_vehicle(vehicle, 0.0, 1.5, each=stream)
        client.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, *proto.ARM)
        t = run_vehicle(vehicle, t, t + 0.1, each=stream)
        assert vehicle.armed
        run_vehicle(vehicle, t, t + 10.1, each=stream)
        assert not vehicle.armed
        assert 'Disarmed by auto preflight disarming' in vehicle.statustexts
    finally:
        client.close()
        vehicle.close()


def test_integer_parameters_are_unpacked_bytewise(flights):
    flight = flights(vehicle_parameters=('COM_RC_IN_MODE', 'COM_OF_LOSS_T', 'COM_OBL_RC_ACT'))
    flight.until_state('offboard')
    flight.run_until(lambda: len(flight.bridge.vehicle_parameters) == 3, 1.0, 'the parameters')
    values = flight.bridge.vehicle_parameters
    assert values == {'COM_RC_IN_MODE': 1, 'COM_OF_LOSS_T': 1.0, 'COM_OBL_RC_ACT': 0}
    assert isinstance(values['COM_RC_IN_MODE'], int)
    packed = proto.param_float_field(1, mavlink.MAV_PARAM_TYPE_INT32)
    assert packed == pytest.approx(1.4e-45, rel=0.01)  # what a naive reader sees


@pytest.mark.parametrize('on_exit, mode', [('hold', (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)),
                                           ('land', (Px4MainMode.AUTO, Px4AutoSubMode.LAND))])
def test_exit_in_flight_leaves_px4_in_the_chosen_mode_never_in_the_failsafe(flights, on_exit,
                                                                            mode):
    flight = flights(on_exit=on_exit)
    flight.until_state('tracking')
    flight.run_until(lambda: flight.t > 8.0, 5.0, 'flying',
                     command=lambda f: f.bridge.set_velocity_command([1.5, 0.0, 0.0], f.t))
    flight.bridge.request_exit(flight.t)
    flight.until_state('exited', max_s=flight.bridge.config.exit_timeout_s)
    assert flight.vehicle.in_mode(*mode) and not flight.vehicle.failsafe
    assert any('PX4 confirms' in text for text in flight.log.texts('info'))
    # the bridge is gone: PX4 goes on in that mode, and never fails safe
    gone = flight.t
    flight.run_until(lambda: flight.t > gone + 5.0, 6.0, 'after the exit', bridge=False)
    assert flight.vehicle.in_mode(*mode) and 'Failsafe activated' not in flight.vehicle.statustexts
    if on_exit == 'hold':
        assert flight.vehicle.armed and flight.vehicle.true_position_ned[2] < -1.5
        assert np.linalg.norm(flight.vehicle.velocity_ned) < 0.05


def test_exit_on_the_ground_is_immediate(flights):
    flight = flights()
    flight.until_state('streaming')
    flight.bridge.request_exit(flight.t)
    assert flight.bridge.exit_done
    assert any('nothing to hand over' in text for text in flight.log.texts('info'))


@pytest.mark.parametrize('mode, command_enu, yaw_ned', [
    ('fixed', [1.0, 0.0, 0.0], 0.0),            # yaw_deg 90 (north, ENU) is NED yaw 0
    ('velocity', [0.0, -1.0, 0.0], math.pi),    # flying south: NED yaw pi
])
def test_the_setpoints_command_the_heading(flights, mode, command_enu, yaw_ned):
    flight = flights(yaw_mode=mode, yaw_deg=90.0)
    flight.until_state('tracking')
    flight.run_until(lambda: flight.t > 12.0, 8.0, 'turning',
                     command=lambda f: f.bridge.set_velocity_command(command_enu, f.t))
    assert flight.vehicle.yaw_setpoint_ned == pytest.approx(yaw_ned, abs=1e-6) or (
        abs(abs(flight.vehicle.yaw_setpoint_ned) - math.pi) < 1e-6 and yaw_ned == math.pi)
    assert abs(math.remainder(flight.vehicle.yaw_ned - yaw_ned, math.tau)) < 0.05
    assert flight.bridge.last_setpoint.yaw_enu is not None
