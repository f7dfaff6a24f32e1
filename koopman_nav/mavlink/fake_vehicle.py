"""
A PX4-like test vehicle over real MAVLink 2 on UDP: the bridge's counterpart without PX4.

It copies what real PX4 v1.14.3 SITL (SIH quadrotor) was seen to do over its offboard link
(docs/px4.md, "The fake vehicle against real PX4"), with a kinematic multicopter:

* it binds its own UDP port and sends to the bridge's (SITL: 14580 -> 14540), answering the
  address that last talked to it; STATUSTEXT goes only to a peer that sent a GCS HEARTBEAT;
* it takes SET_POSITION_TARGET_LOCAL_NED velocity or position setpoints (yaw optional) in
  MAV_FRAME_LOCAL_NED only, and counts and ignores anything else;
* OFFBOARD is ACKed and shown in the HEARTBEAT even with no stream and disarmed; arming is the
  gate: TEMPORARILY_REJECTED during the first ``arming_ready_after_s`` after boot, and without
  more than a second of setpoint stream;
* velocity setpoints are followed loosely (``velocity_tracking_ratio``) and a slow disturbance
  makes zero velocity drift; position setpoints (and Hold) are held by a position loop;
* the position estimate wanders from the truth (``estimate_error_std_m``); the telemetry
  reports the estimate, ``true_position_ned`` keeps the truth;
* COM_OF_LOSS_T after the last setpoint, armed in OFFBOARD: "Failsafe activated", Position
  mode (without RC: descend at ``descent_speed_m_s``), land, "Disarmed by landing";
* it disarms on the ground after COM_DISARM_PRFLT without a take-off;
* it answers MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM and MAV_CMD_NAV_LAND, and
  PARAM_REQUEST_READ with integer parameters bit-packed into the float field;
* it sends HEARTBEAT, LOCAL_POSITION_NED, ATTITUDE, EXTENDED_SYS_STATE, SYS_STATUS and
  HOME_POSITION (home is set at arming).

``step(now_s)`` does one cycle at the caller's clock, so tests run it deterministically. Run it
standalone (wall clock) to try the bridge without PX4::

    python -m koopman_nav.mavlink.fake_vehicle --local-port 14580 --remote-port 14540
"""

from __future__ import annotations

import argparse
import math
import socket
import time

from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.fake_vehicle_config import _SENSORS, FakeVehicleConfig, IDEAL, PARAMETERS
from koopman_nav.mavlink.protocol import mavlink, Px4AutoSubMode, Px4MainMode
import numpy as np

__all__ = ['FakeVehicle', 'FakeVehicleConfig', 'IDEAL', 'main', 'PARAMETERS']

LOCALHOST = '127.0.0.1'
UDP_MAX_PACKET_BYTES = 65535
MAX_STEP_S = 0.1  # [s] longer gaps between steps are integrated as this (a paused process)
GROUND_EPSILON_M = 0.05  # [m] this close above the ground (true NED z >= -epsilon) is on it
TAKEOFF_HEIGHT_M = 0.3  # [m] above this the vehicle counts as taken off (no preflight disarm)
PRINT_PERIOD_S = 1.0  # [s] status line period of the standalone run
STANDALONE_RATE_HZ = 100.0  # [Hz] step rate of the standalone run


class _Sender:
    """The file object pymavlink's packer writes to: one UDP datagram per message."""

    def __init__(self, sock: socket.socket, address: tuple[str, int]) -> None:
        self.sock = sock
        self.address = address
        self.muted = False

    def write(self, buf: bytes) -> None:
        if not self.muted:
            try:
                self.sock.sendto(buf, self.address)
            except OSError:
                pass  # nobody listening yet: UDP drops it, as it would for PX4


class FakeVehicle:
    """
    The PX4-like vehicle; see the module docstring. Close it with ``close()``.

    Inspectable state: ``position_ned`` (the estimate it reports), ``true_position_ned``,
    ``velocity_ned``, ``setpoint_ned``, ``setpoint_kind`` ('velocity' or 'position'),
    ``yaw_setpoint_ned``, ``yaw_ned``, ``armed``, ``custom_mode``, ``failsafe``,
    ``accepted_setpoints``, ``ignored_setpoints``, ``commands`` (every (command, param1,
    param2, param3) received), ``acks`` ((command, result) sent), ``statustexts``,
    ``heartbeats_received``, ``wire_markers`` (the first byte of every datagram received: 0xFD
    is MAVLink 2, 0xFE MAVLink 1).
    """

    def __init__(self, config: FakeVehicleConfig = FakeVehicleConfig()) -> None:
        self.config = config
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((LOCALHOST, config.local_port))
        self._sock.setblocking(False)
        self._sender = _Sender(self._sock, (LOCALHOST, config.remote_port))
        self.mav = mavlink.MAVLink(self._sender, srcSystem=config.system_id,
                                   srcComponent=config.component_id)
        self._rng = np.random.default_rng(config.seed)
        self.true_position_ned = np.zeros(3)
        self._estimate_error = np.zeros(3)
        self._drift_ned = np.zeros(3)
        self.velocity_ned = np.zeros(3)
        self.setpoint_ned = np.zeros(3)
        self.setpoint_kind = 'velocity'
        self.yaw_setpoint_ned: float | None = None
        self.yaw_ned = float(config.yaw_ned_rad)
        self.armed = False
        self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
        self.failsafe = False
        self.accepted_setpoints = 0
        self.ignored_setpoints = 0
        self.commands: list[tuple[int, float, float, float]] = []
        self.acks: list[tuple[int, int]] = []
        self.statustexts: list[str] = []
        self.heartbeats_received = 0
        self.wire_markers: set[int] = set()
        self._gcs_heard = False
        self._arm_rejections_left = config.arm_rejections
        self._last_setpoint_s: float | None = None
        self._stream_since_s: float | None = None
        self._last_step_s: float | None = None
        self._start_s: float | None = None
        self._armed_s: float | None = None
        self._took_off = False
        self._touchdown_s: float | None = None
        self._hold_ned: np.ndarray | None = None
        self._home_ned = np.zeros(3)
        self._next_heartbeat_s = -math.inf
        self._next_telemetry_s = -math.inf

    @property
    def port(self) -> int:
        """Return the UDP port it listens on."""
        return self._sock.getsockname()[1]

    @property
    def position_ned(self) -> np.ndarray:
        """Return the position estimate [m, local NED]: the truth plus the estimate's error."""
        return self.true_position_ned + self._estimate_error

    def mute(self) -> None:
        """Stop sending anything (a lost link); it still listens."""
        self._sender.muted = True

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()

    def in_mode(self, main: int, sub: int | None = None) -> bool:
        """Whether its custom mode has main mode ``main`` (and sub mode ``sub``)."""
        mode_main, mode_sub = proto.decode_px4_custom_mode(self.custom_mode)
        return mode_main == main and (sub is None or mode_sub == sub)

    def step(self, now_s: float) -> None:
        """Receive, apply PX4's rules, integrate the motion and send what is due."""
        if self._start_s is None or self._last_step_s is None:
            self._start_s = self._last_step_s = now_s
        self._receive(now_s)
        self._check_offboard_loss(now_s)
        dt = min(max(now_s - self._last_step_s, 0.0), MAX_STEP_S)
        self._last_step_s = now_s
        self._move(dt, now_s)
        self._send_due(now_s)

    # --- input --------------------------------------------------------------------------

    def _receive(self, now_s: float) -> None:
        while True:
            try:
                data, address = self._sock.recvfrom(UDP_MAX_PACKET_BYTES)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ECONNREFUSED reported for an earlier datagram
            self._sender.address = address  # like PX4: answer whoever talks to us
            if data:
                self.wire_markers.add(data[0])
            for msg in self.mav.parse_buffer(data) or []:
                self._handle(msg, now_s)

    def _handle(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == 'HEARTBEAT':
            self.heartbeats_received += 1
            self._gcs_heard = self._gcs_heard or msg.type == mavlink.MAV_TYPE_GCS
        elif kind == 'SET_POSITION_TARGET_LOCAL_NED' and self._addressed(msg):
            self._on_setpoint(msg, now_s)
        elif kind == 'COMMAND_LONG' and self._addressed(msg):
            self._on_command(msg, now_s)
        elif kind == 'PARAM_REQUEST_READ' and self._addressed(msg):
            self._on_param_request(msg)

    def _addressed(self, msg) -> bool:
        return (msg.target_system in (0, self.config.system_id)
                and msg.target_component in (0, self.config.component_id))

    def _stream_alive(self, now_s: float, gap_s: float) -> bool:
        return self._last_setpoint_s is not None and now_s - self._last_setpoint_s <= gap_s

    def _on_setpoint(self, msg, now_s: float) -> None:
        if proto.is_velocity_setpoint(msg.type_mask, msg.coordinate_frame):
            kind, vector = 'velocity', np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        elif proto.is_position_setpoint(msg.type_mask, msg.coordinate_frame):
            kind, vector = 'position', np.array([msg.x, msg.y, msg.z], dtype=float)
        else:
            self.ignored_setpoints += 1
            return
        yaw = float(msg.yaw) if proto.uses_yaw(msg.type_mask) else None
        if not np.all(np.isfinite(vector)) or (yaw is not None and not math.isfinite(yaw)):
            self.ignored_setpoints += 1
            return
        if not self._stream_alive(now_s, 1.0 / self.config.min_setpoint_rate_hz):
            self._stream_since_s = now_s  # a new stream starts: proof of life from now on
        self._last_setpoint_s = now_s
        self.setpoint_kind, self.setpoint_ned, self.yaw_setpoint_ned = kind, vector, yaw
        self.accepted_setpoints += 1
        if self.failsafe and self.in_mode(Px4MainMode.POSCTL):
            # Seen on SITL: a resumed stream takes the vehicle back into OFFBOARD control.
            self.failsafe = False
            self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.OFFBOARD)

    def _stream_ready(self, now_s: float, needed_s: float) -> bool:
        return (self._stream_alive(now_s, 1.0 / self.config.min_setpoint_rate_hz)
                and self._stream_since_s is not None and now_s - self._stream_since_s > needed_s)

    def _on_command(self, msg, now_s: float) -> None:
        self.commands.append((msg.command, msg.param1, msg.param2, msg.param3))
        result = mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            elif (main == Px4MainMode.OFFBOARD and self.config.offboard_requires_stream
                  and not self._stream_ready(now_s, self.config.arm_min_stream_s)):
                result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            else:
                self._set_mode(main, sub)
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == proto.ARM[0]:
                result = self._arm(now_s)
            else:
                self.armed = False
        elif msg.command == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.acks.append((msg.command, result))
        self.mav.send(self.mav.command_ack_encode(msg.command, result,
                                                  target_system=msg.get_srcSystem(),
                                                  target_component=msg.get_srcComponent()))

    def _arm(self, now_s: float) -> int:
        assert self._start_s is not None  # set by the first step
        if now_s - self._start_s < self.config.arming_ready_after_s:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no reason given, as on SITL
        if self.in_mode(Px4MainMode.OFFBOARD) and not self._stream_ready(
                now_s, self.config.arm_min_stream_s):
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if self._arm_rejections_left > 0:
            self._arm_rejections_left -= 1
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, 'Arming denied')
            return mavlink.MAV_RESULT_DENIED
        if not self.armed:
            self.armed = True
            self._armed_s = now_s
            self._took_off = False
            self._home_ned = self.position_ned.copy()
        return mavlink.MAV_RESULT_ACCEPTED

    def _set_mode(self, main: int, sub: int = 0) -> None:
        self.custom_mode = proto.encode_px4_custom_mode(main, sub)
        self.failsafe = False
        self._hold_ned = (self.position_ned.copy()
                          if self.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER) else None)

    def _on_param_request(self, msg) -> None:
        name = proto.param_name(msg)
        if name not in PARAMETERS:
            return  # PX4 stays silent about an unknown parameter
        value, kind = PARAMETERS[name]
        index = list(PARAMETERS).index(name)
        self.mav.send(self.mav.param_value_encode(name.encode(),
                                                  proto.param_float_field(value, kind), kind,
                                                  len(PARAMETERS), index))

    # --- behaviour ----------------------------------------------------------------------

    def _check_offboard_loss(self, now_s: float) -> None:
        if self.armed and self.in_mode(Px4MainMode.OFFBOARD) and not self._stream_alive(
                now_s, self.config.offboard_loss_timeout_s):
            # COM_OBL_RC_ACT = 0: Position mode; with no RC it can only descend and land.
            self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.POSCTL)
            self.failsafe = True
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, 'Failsafe activated')

    def _position_loop(self, target_ned: np.ndarray) -> np.ndarray:
        velocity = self.config.position_gain_per_s * (target_ned - self.position_ned)
        speed = float(np.linalg.norm(velocity))
        if speed > self.config.max_hold_speed_m_s:
            velocity *= self.config.max_hold_speed_m_s / speed
        return velocity

    def _velocity_target(self) -> tuple[np.ndarray, bool]:
        """Return the velocity the inner loop tracks, and whether it is under position control."""
        if not self.armed:
            return np.zeros(3), True
        if self.failsafe or self.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND):
            return np.array([0.0, 0.0, self.config.descent_speed_m_s]), False  # NED: down
        if self.in_mode(Px4MainMode.OFFBOARD):
            if self.setpoint_kind == 'position':
                return self._position_loop(self.setpoint_ned), True
            return self.config.velocity_tracking_ratio * self.setpoint_ned, False
        if self._hold_ned is None:
            self._hold_ned = self.position_ned.copy()
        return self._position_loop(self._hold_ned), True  # any other mode holds

    def _advance_random(self, dt: float) -> None:
        cfg = self.config
        for state, std, tau in ((self._drift_ned, cfg.drift_speed_std_m_s,
                                 cfg.drift_time_constant_s),
                                (self._estimate_error, cfg.estimate_error_std_m,
                                 cfg.estimate_time_constant_s)):
            if std > 0.0 and dt > 0.0:  # Ornstein-Uhlenbeck, exact discretisation
                decay = math.exp(-dt / tau)
                state *= decay
                state += std * math.sqrt(1.0 - decay * decay) * self._rng.standard_normal(3)
        self._drift_ned[2] = 0.0  # the altitude loop holds height against it

    def _move(self, dt: float, now_s: float) -> None:
        self._advance_random(dt)
        target, position_controlled = self._velocity_target()
        acceleration = self.config.velocity_gain_per_s * (target - self.velocity_ned)
        norm = float(np.linalg.norm(acceleration))
        if norm > self.config.max_acceleration_m_s2:
            acceleration *= self.config.max_acceleration_m_s2 / norm
        # Never step past the setpoint (a long dt would overshoot with the explicit step).
        step = acceleration * dt
        reach = target - self.velocity_ned
        self.velocity_ned = np.where(np.abs(step) > np.abs(reach), target,
                                     self.velocity_ned + step)
        airborne = self.true_position_ned[2] < -GROUND_EPSILON_M
        # The disturbance moves the vehicle unless its position loop (on the estimate) holds.
        drift = self._drift_ned if (airborne and not position_controlled) else 0.0
        self.true_position_ned = self.true_position_ned + dt * (self.velocity_ned + drift)
        if self.true_position_ned[2] >= 0.0:  # the ground (NED z = 0) stops the descent
            self.true_position_ned[2] = 0.0
            self.velocity_ned[2] = min(self.velocity_ned[2], 0.0)
            if not self.armed:
                self.velocity_ned[:] = 0.0
        if self.yaw_setpoint_ned is not None and self.in_mode(Px4MainMode.OFFBOARD):
            error = math.remainder(self.yaw_setpoint_ned - self.yaw_ned, math.tau)
            turn = self.config.yaw_rate_rad_s * dt
            self.yaw_ned = math.remainder(self.yaw_ned + max(-turn, min(turn, error)), math.tau)
        self._ground_rules(now_s)

    def _ground_rules(self, now_s: float) -> None:
        if not self.armed:
            return
        if -self.true_position_ned[2] > TAKEOFF_HEIGHT_M:
            self._took_off = True
        on_ground = self._on_ground()
        assert self._armed_s is not None  # set when it armed
        if not self._took_off and now_s - self._armed_s >= self.config.preflight_disarm_s:
            self.armed = False
            self._statustext(mavlink.MAV_SEVERITY_INFO, 'Disarmed by auto preflight disarming')
            return
        landing = self.failsafe or self.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
        if not (landing and on_ground and self._took_off):
            self._touchdown_s = None
            return
        if self._touchdown_s is None:
            self._touchdown_s = now_s
        elif now_s - self._touchdown_s >= self.config.disarm_after_landing_s:
            self.armed = False
            self._statustext(mavlink.MAV_SEVERITY_INFO, 'Disarmed by landing')

    def _on_ground(self) -> bool:
        return self.true_position_ned[2] >= -GROUND_EPSILON_M

    # --- output -------------------------------------------------------------------------

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        if self._gcs_heard:  # PX4 sends STATUSTEXT only to a link with a GCS peer
            self.mav.send(self.mav.statustext_encode(severity, text.encode()))

    def _send_due(self, now_s: float) -> None:
        assert self._start_s is not None  # set by the first step
        boot_ms = proto.time_boot_ms(now_s - self._start_s)
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 1.0 / self.config.heartbeat_rate_hz
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = (mavlink.MAV_STATE_CRITICAL if self.failsafe else
                      mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY)
            self.mav.send(self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode,
                self.custom_mode, status))
            landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if self._on_ground()
                      else mavlink.MAV_LANDED_STATE_IN_AIR)
            self.mav.send(self.mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
            self.mav.send(self.mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS, 0, 0, -1, -1,
                                                     0, 0, 0, 0, 0, 0))
            h = self._home_ned
            self.mav.send(self.mav.home_position_encode(0, 0, 0, *h, [1.0, 0.0, 0.0, 0.0],
                                                        0.0, 0.0, 0.0))
        if now_s >= self._next_telemetry_s:
            self._next_telemetry_s = now_s + 1.0 / self.config.telemetry_rate_hz
            p, v = self.position_ned, self.velocity_ned
            self.mav.send(self.mav.local_position_ned_encode(boot_ms, *p, *v))
            self.mav.send(self.mav.attitude_encode(boot_ms, 0.0, 0.0, self.yaw_ned,
                                                   0.0, 0.0, 0.0))


def main(argv: list[str] | None = None) -> None:
    """Run a fake vehicle on the wall clock until Ctrl-C or ``--duration``."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--local-port', type=int, default=14580,
                        help='UDP port to bind on 127.0.0.1 (SITL: 14580)')
    parser.add_argument('--remote-port', type=int, default=14540,
                        help="the bridge's UDP port (SITL: 14540)")
    parser.add_argument('--arm-rejections', type=int, default=0,
                        help='refuse this many arm requests first')
    parser.add_argument('--arming-ready-after', type=float,
                        default=FakeVehicleConfig.arming_ready_after_s, metavar='S',
                        help='arming is TEMPORARILY_REJECTED this long after start '
                             '(default: %(default)s s, as PX4 SITL after boot)')
    parser.add_argument('--ideal', action='store_true',
                        help='no loose tracking, drift, estimate error or boot delay')
    parser.add_argument('--seed', type=int, default=0, help='seed of the drift and estimate')
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (0: run until Ctrl-C)')
    args = parser.parse_args(argv)
    options = {'local_port': args.local_port, 'remote_port': args.remote_port,
               'arm_rejections': args.arm_rejections, 'seed': args.seed,
               'arming_ready_after_s': args.arming_ready_after}
    if args.ideal:
        options.update(IDEAL)
    vehicle = FakeVehicle(FakeVehicleConfig(**options))
    start = time.monotonic()
    next_print = start
    try:
        while args.duration <= 0.0 or time.monotonic() - start < args.duration:
            now = time.monotonic()
            vehicle.step(now)
            if now >= next_print:
                next_print = now + PRINT_PERIOD_S
                print(f'{now - start:7.1f} s  {proto.mode_name(vehicle.custom_mode):10s} '
                      f'armed={vehicle.armed!s:5s} NED p={np.round(vehicle.position_ned, 2)} '
                      f'v={np.round(vehicle.velocity_ned, 2)}', flush=True)
            time.sleep(1.0 / STANDALONE_RATE_HZ)
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()


if __name__ == '__main__':
    main()
