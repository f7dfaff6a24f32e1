"""A PX4-like test vehicle over real MAVLink 2 on UDP: the bridge's counterpart without PX4.

It behaves as the PX4 documentation describes the offboard interface, and as PX4 v1.14 SITL
was seen to behave, with a kinematic multicopter that follows velocity setpoints through
PX4's velocity loop (gain MPC_XY_VEL_P_ACC, acceleration bound MPC_ACC_HOR):

* it binds its own UDP port and sends to the bridge's, as SITL's offboard link sends from
  14580 to 14540, and answers the address that last talked to it;
* it takes SET_POSITION_TARGET_LOCAL_NED only with MAV_FRAME_LOCAL_NED and the velocity-only
  type mask, and counts (and otherwise ignores) anything else;
* it refuses OFFBOARD (MAV_RESULT_TEMPORARILY_REJECTED, or, with ``ack_refused_offboard``,
  an accepting ACK without the switch, as PX4 v1.14 SITL does) unless setpoints have streamed
  above 2 Hz for more than 1 s, and leaves OFFBOARD when the stream stops for COM_OF_LOSS_T: the
  failsafe of COM_OBL_RC_ACT = 0 (Position mode) which, without RC, descends, lands and
  disarms, with the "Failsafe activated" STATUSTEXT;
* it acknowledges MAV_CMD_DO_SET_MODE, MAV_CMD_COMPONENT_ARM_DISARM (refusing the first
  ``arm_rejections`` arm requests) and MAV_CMD_NAV_LAND, and answers UNSUPPORTED otherwise;
* it sends HEARTBEAT (PX4 custom mode, armed flag), LOCAL_POSITION_NED, ATTITUDE and
  EXTENDED_SYS_STATE.

``step(now_s)`` does one cycle at the caller's clock, so tests run it deterministically. Run it
standalone (wall clock) to try the bridge without PX4::

    python -m koopman_nav.mavlink.fake_vehicle --local-port 14580 --remote-port 14540
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
import socket
import time

import numpy as np

from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.protocol import mavlink, Px4AutoSubMode, Px4MainMode

LOCALHOST = '127.0.0.1'
UDP_MAX_PACKET_BYTES = 65535
MAX_STEP_S = 0.1  # [s] longer gaps between steps are integrated as this (a paused process)
GROUND_EPSILON_M = 0.05  # [m] this close above the ground (NED z >= -epsilon) is on it
PRINT_PERIOD_S = 1.0  # [s] status line period of the standalone run
STANDALONE_RATE_HZ = 100.0  # [Hz] step rate of the standalone run


@dataclass(frozen=True)
class FakeVehicleConfig:
    """Parameters of :class:`FakeVehicle` (PX4 names in brackets).

    local_port: UDP port it binds on 127.0.0.1 (0: any free port; SITL: 14580).
    remote_port: UDP port it sends to until someone talks to it (SITL: 14540).
    system_id, component_id: its MAVLink ids (PX4: 1, MAV_COMP_ID_AUTOPILOT1).
    heartbeat_rate_hz: HEARTBEAT and EXTENDED_SYS_STATE rate [Hz] (PX4: 1).
    telemetry_rate_hz: LOCAL_POSITION_NED and ATTITUDE rate [Hz].
    velocity_gain_per_s: [MPC_XY_VEL_P_ACC] gain of its velocity loop, dv/dt = K (v_sp - v)
        [1/s]; 1.8, PX4's default and the MPC's model.
    max_acceleration_m_s2: [MPC_ACC_HOR] bound on the norm of that acceleration [m/s^2].
    min_setpoint_rate_hz: the proof-of-life rate of the setpoint stream [Hz] (PX4: 2).
    offboard_min_stream_s: stream needed before OFFBOARD is accepted [s] (PX4: 1).
    offboard_loss_timeout_s: [COM_OF_LOSS_T] stream gap that leaves OFFBOARD [s] (PX4: 1).
    descent_speed_m_s: landing and failsafe descent speed [m/s] (SITL: about 0.7).
    arm_rejections: how many arm requests it refuses (MAV_RESULT_DENIED) before accepting.
    ack_refused_offboard: acknowledge a refused OFFBOARD request with MAV_RESULT_ACCEPTED and
        stay in the old mode (PX4 v1.14 SITL: only the HEARTBEAT tells).
    yaw_ned_rad: its constant heading in NED [rad].
    """

    local_port: int = 0
    remote_port: int = 14540
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_rate_hz: float = 1.0
    telemetry_rate_hz: float = 30.0
    velocity_gain_per_s: float = 1.8
    max_acceleration_m_s2: float = 3.0
    min_setpoint_rate_hz: float = 2.0
    offboard_min_stream_s: float = 1.0
    offboard_loss_timeout_s: float = 1.0
    descent_speed_m_s: float = 0.7
    arm_rejections: int = 0
    ack_refused_offboard: bool = False
    yaw_ned_rad: float = 0.0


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
    """The PX4-like vehicle; see the module docstring. Close it with ``close()``.

    Inspectable state: ``position_ned``, ``velocity_ned``, ``setpoint_ned``, ``armed``,
    ``custom_mode``, ``accepted_setpoints``, ``ignored_setpoints``, ``commands`` (every
    (command, param1, param2, param3) received), ``acks`` ((command, result) sent),
    ``statustexts``, ``heartbeats_received``, ``wire_markers`` (the first byte of every datagram
    received: 0xFD is MAVLink 2, 0xFE MAVLink 1).
    """

    def __init__(self, config: FakeVehicleConfig = FakeVehicleConfig()) -> None:
        self.config = config
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((LOCALHOST, config.local_port))
        self._sock.setblocking(False)
        self._sender = _Sender(self._sock, (LOCALHOST, config.remote_port))
        self.mav = mavlink.MAVLink(self._sender, srcSystem=config.system_id,
                                   srcComponent=config.component_id)
        self.position_ned = np.zeros(3)
        self.velocity_ned = np.zeros(3)
        self.setpoint_ned = np.zeros(3)
        self.armed = False
        self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.AUTO, Px4AutoSubMode.LOITER)
        self.accepted_setpoints = 0
        self.ignored_setpoints = 0
        self.commands: list[tuple[int, float, float, float]] = []
        self.acks: list[tuple[int, int]] = []
        self.statustexts: list[str] = []
        self.heartbeats_received = 0
        self.wire_markers: set[int] = set()
        self._arm_rejections_left = config.arm_rejections
        self._last_setpoint_s: float | None = None
        self._stream_since_s: float | None = None
        self._failsafe = False
        self._last_step_s: float | None = None
        self._start_s: float | None = None
        self._next_heartbeat_s = -math.inf
        self._next_telemetry_s = -math.inf

    @property
    def port(self) -> int:
        """The UDP port it listens on."""
        return self._sock.getsockname()[1]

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
        """Receive, apply the offboard rules, integrate the motion and send what is due."""
        if self._start_s is None:
            self._start_s = self._last_step_s = now_s
        self._receive(now_s)
        self._check_offboard_loss(now_s)
        dt = min(max(now_s - self._last_step_s, 0.0), MAX_STEP_S)
        self._last_step_s = now_s
        self._move(dt)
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
        elif kind == 'SET_POSITION_TARGET_LOCAL_NED' and self._addressed(msg):
            self._on_setpoint(msg, now_s)
        elif kind == 'COMMAND_LONG' and self._addressed(msg):
            self._on_command(msg, now_s)

    def _addressed(self, msg) -> bool:
        return (msg.target_system in (0, self.config.system_id)
                and msg.target_component in (0, self.config.component_id))

    def _stream_alive(self, now_s: float, gap_s: float) -> bool:
        return self._last_setpoint_s is not None and now_s - self._last_setpoint_s <= gap_s

    def _on_setpoint(self, msg, now_s: float) -> None:
        velocity = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
        if not proto.is_velocity_setpoint(msg.type_mask, msg.coordinate_frame) or not np.all(
                np.isfinite(velocity)):
            self.ignored_setpoints += 1
            return
        if not self._stream_alive(now_s, 1.0 / self.config.min_setpoint_rate_hz):
            self._stream_since_s = now_s  # a new stream starts: proof of life from now on
        self._last_setpoint_s = now_s
        self.setpoint_ned = velocity
        self.accepted_setpoints += 1

    def _offboard_ready(self, now_s: float) -> bool:
        return (self._stream_alive(now_s, 1.0 / self.config.min_setpoint_rate_hz)
                and now_s - self._stream_since_s > self.config.offboard_min_stream_s)

    def _on_command(self, msg, now_s: float) -> None:
        self.commands.append((msg.command, msg.param1, msg.param2, msg.param3))
        result = mavlink.MAV_RESULT_ACCEPTED
        if msg.command == mavlink.MAV_CMD_DO_SET_MODE:
            main, sub = int(msg.param2), int(msg.param3)
            if not int(msg.param1) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = mavlink.MAV_RESULT_UNSUPPORTED
            elif main == Px4MainMode.OFFBOARD and not self._offboard_ready(now_s):
                result = (mavlink.MAV_RESULT_ACCEPTED if self.config.ack_refused_offboard
                          else mavlink.MAV_RESULT_TEMPORARILY_REJECTED)
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL,
                                 'Switching to Offboard is currently not available')
            else:
                self.custom_mode = proto.encode_px4_custom_mode(main, sub)
                self._failsafe = False
        elif msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == proto.ARM[0] and self._arm_rejections_left > 0:
                self._arm_rejections_left -= 1
                result = mavlink.MAV_RESULT_DENIED
                self._statustext(mavlink.MAV_SEVERITY_CRITICAL, 'Arming denied')
            else:
                self.armed = msg.param1 == proto.ARM[0]
        elif msg.command == mavlink.MAV_CMD_NAV_LAND:
            self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.AUTO,
                                                            Px4AutoSubMode.LAND)
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        self.acks.append((msg.command, result))
        self.mav.send(self.mav.command_ack_encode(msg.command, result,
                                                  target_system=msg.get_srcSystem(),
                                                  target_component=msg.get_srcComponent()))

    # --- behaviour ----------------------------------------------------------------------

    def _check_offboard_loss(self, now_s: float) -> None:
        if self.in_mode(Px4MainMode.OFFBOARD) and not self._stream_alive(
                now_s, self.config.offboard_loss_timeout_s):
            # COM_OBL_RC_ACT = 0: Position mode; with no RC it can only descend and land.
            self.custom_mode = proto.encode_px4_custom_mode(Px4MainMode.POSCTL)
            self._failsafe = True
            self._statustext(mavlink.MAV_SEVERITY_CRITICAL, 'Failsafe activated')

    def _velocity_target(self) -> np.ndarray:
        if not self.armed:
            return np.zeros(3)
        if self._failsafe or self.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND):
            return np.array([0.0, 0.0, self.config.descent_speed_m_s])  # NED: down
        if self.in_mode(Px4MainMode.OFFBOARD):
            return self.setpoint_ned
        return np.zeros(3)  # any other mode holds

    def _move(self, dt: float) -> None:
        target = self._velocity_target()
        acceleration = self.config.velocity_gain_per_s * (target - self.velocity_ned)
        norm = float(np.linalg.norm(acceleration))
        if norm > self.config.max_acceleration_m_s2:
            acceleration *= self.config.max_acceleration_m_s2 / norm
        # Never step past the setpoint (a long dt would overshoot with the explicit step).
        step = acceleration * dt
        reach = target - self.velocity_ned
        self.velocity_ned = np.where(np.abs(step) > np.abs(reach), target,
                                     self.velocity_ned + step)
        self.position_ned = self.position_ned + dt * self.velocity_ned
        if self.position_ned[2] >= 0.0:  # the ground (NED z = 0) stops the descent
            self.position_ned[2] = 0.0
            self.velocity_ned[2] = min(self.velocity_ned[2], 0.0)
            if not self.armed:
                self.velocity_ned[:] = 0.0
        landing = self._failsafe or self.in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND)
        if self.armed and landing and self._on_ground():
            self.armed = False
            self._statustext(mavlink.MAV_SEVERITY_INFO, 'Disarmed by landing')

    def _on_ground(self) -> bool:
        return self.position_ned[2] >= -GROUND_EPSILON_M

    # --- output -------------------------------------------------------------------------

    def _statustext(self, severity: int, text: str) -> None:
        self.statustexts.append(text)
        self.mav.send(self.mav.statustext_encode(severity, text.encode()))

    def _send_due(self, now_s: float) -> None:
        boot_ms = proto.time_boot_ms(now_s - self._start_s)
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 1.0 / self.config.heartbeat_rate_hz
            base_mode = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            self.mav.send(self.mav.heartbeat_encode(
                mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode,
                self.custom_mode, status))
            landed = (mavlink.MAV_LANDED_STATE_ON_GROUND if self._on_ground()
                      else mavlink.MAV_LANDED_STATE_IN_AIR)
            self.mav.send(self.mav.extended_sys_state_encode(
                mavlink.MAV_VTOL_STATE_UNDEFINED, landed))
        if now_s >= self._next_telemetry_s:
            self._next_telemetry_s = now_s + 1.0 / self.config.telemetry_rate_hz
            p, v = self.position_ned, self.velocity_ned
            self.mav.send(self.mav.local_position_ned_encode(boot_ms, *p, *v))
            self.mav.send(self.mav.attitude_encode(boot_ms, 0.0, 0.0, self.config.yaw_ned_rad,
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
    parser.add_argument('--duration', type=float, default=0.0,
                        help='stop after this many seconds (0: run until Ctrl-C)')
    args = parser.parse_args(argv)
    vehicle = FakeVehicle(FakeVehicleConfig(local_port=args.local_port,
                                            remote_port=args.remote_port,
                                            arm_rejections=args.arm_rejections))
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
