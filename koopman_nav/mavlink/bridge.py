"""MavlinkBridge: flies a PX4 vehicle in OFFBOARD with velocity setpoints, driven by ``update``.

The bridge owns one pymavlink connection and does nothing on its own: every call of
``update(now_s)`` reads what has arrived (never blocking), advances the mission state machine,
and sends our HEARTBEAT and the velocity setpoint when they are due. Time is whatever clock the
caller passes, so the tests step it deterministically and the ROS node calls it from a timer.

Mission (each transition logged once; ``state`` holds the :class:`BridgeState`)::

    waiting_for_heartbeat -> streaming -> offboard -> arming -> takeoff -> tracking
        -> hover (at the goal) [-> landing -> landed]

* ``streaming``: zero-velocity setpoints for ``offboard_warmup_s``, as PX4 refuses OFFBOARD
  before more than 1 s of stream.
* ``offboard`` and ``arming``: MAV_CMD_DO_SET_MODE (PX4 custom main mode OFFBOARD) and
  MAV_CMD_COMPONENT_ARM_DISARM, each checked by its COMMAND_ACK, resent up to
  ``command_retries`` times, and confirmed by the vehicle's HEARTBEAT (custom_mode, armed flag):
  on PX4 an accepting ACK alone does not prove the switch.
* ``takeoff``: climb at ``takeoff_speed_m_s`` in OFFBOARD to ``takeoff_altitude_m`` above the
  position where the vehicle armed.
* ``tracking``: the latest velocity command (``set_velocity_command``) is streamed; when it is
  older than ``command_timeout_s`` the watchdog streams zero velocity (hover) and says so.
* ``hover``: within ``goal_tolerance_m`` of the goal; with ``land_at_goal`` the bridge sends
  MAV_CMD_NAV_LAND after ``hover_before_land_s`` (``landing``) and ends ``landed`` once the
  vehicle disarms or reports being on the ground.
* ``link_lost`` (no vehicle HEARTBEAT for ``heartbeat_timeout_s``) and ``failed`` (a command
  refused after its retries, the vehicle left OFFBOARD or disarmed in flight) are final; the
  bridge keeps streaming zero velocity in both, so a vehicle that still listens holds still.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
import enum
import logging
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from koopman_nav.mavlink import frames
from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.config import BridgeConfig
from koopman_nav.mavlink.protocol import mavlink, Px4AutoSubMode, Px4MainMode

# We announce ourselves as a ground station: PX4 sends STATUSTEXT (e.g. "Failsafe activated")
# only to links whose peer sent a GCS heartbeat (observed on PX4 v1.14 SITL).
OWN_MAV_TYPE = mavlink.MAV_TYPE_GCS
# Hover ends (tracking again) only beyond this many goal tolerances from the goal: a vehicle
# that overshoots a little while braking at the goal keeps hovering instead of chattering.
HOVER_EXIT_TOLERANCES = 2.0
MAX_MESSAGES_PER_UPDATE = 2000  # bound on the reads of one update (a flood cannot stall it)
_WARNING_SEVERITY = mavlink.MAV_SEVERITY_WARNING  # STATUSTEXT at or below: logged as warnings


class BridgeState(str, enum.Enum):
    """States of the mission; the value is what /px4_bridge/state publishes."""

    WAITING_FOR_HEARTBEAT = 'waiting_for_heartbeat'
    STREAMING = 'streaming'
    OFFBOARD = 'offboard'
    ARMING = 'arming'
    TAKEOFF = 'takeoff'
    TRACKING = 'tracking'
    HOVER = 'hover'
    LANDING = 'landing'
    LANDED = 'landed'
    LINK_LOST = 'link_lost'
    FAILED = 'failed'


FINAL_STATES = frozenset({BridgeState.LANDED, BridgeState.LINK_LOST, BridgeState.FAILED})
# States in which the vehicle must stay armed in OFFBOARD under our setpoints.
_OFFBOARD_FLIGHT = frozenset({BridgeState.TAKEOFF, BridgeState.TRACKING, BridgeState.HOVER})
_SILENT = frozenset({BridgeState.WAITING_FOR_HEARTBEAT, BridgeState.LANDED})  # no setpoints


@dataclass(frozen=True)
class UavState:
    """The vehicle's state in ROS conventions: ENU ``map`` and FLU ``base_link``.

    position_enu [m] (PX4's local position plus ``local_origin_m``), velocity_enu [m/s] (in
    the map frame), orientation_xyzw (FLU in ENU; the identity until an ATTITUDE arrives),
    received_s: the caller's clock at receipt [s].
    """

    position_enu: NDArray[np.float64]
    velocity_enu: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]
    received_s: float


@dataclass
class _Command:
    """A COMMAND_LONG in flight: its ACKs, resends and confirmation."""

    command: int
    params: tuple[float, ...]
    what: str
    attempts: int = 0
    sent_s: float | None = None
    result: int | None = None      # the newest ACK result not yet looked at
    accepted_s: float | None = None
    rejected: bool = False
    last_problem: str = 'no COMMAND_ACK'


def open_connection(config: BridgeConfig):
    """The pymavlink connection of ``config`` (MAVLink 2, our system and component ids)."""
    from pymavlink import mavutil  # imported here: protocol set MAVLINK20 first

    return mavutil.mavlink_connection(config.connection, baud=config.baud_rate,
                                      source_system=config.system_id,
                                      source_component=config.component_id,
                                      dialect=proto.DIALECT, autoreconnect=True)


class MavlinkBridge:
    """The PX4 offboard bridge; see the module docstring for the mission.

    Public API: ``update(now_s)``, ``set_velocity_command(velocity_enu, now_s)``,
    ``set_goal(goal_enu)``, ``take_uav_state()``, ``close()``; read-only ``state``,
    ``failure``, ``uav_state``, ``last_setpoint_enu``, ``vehicle_mode`` and ``vehicle_armed``.

    Args
    ----
    config: the parameters.
    logger: anything with info/warning/error methods (a logging.Logger, an rclpy logger).
    connect: opens the connection from the config; raising OSError or ValueError means
        "retry in heartbeat_period_s" (a port in use, a missing serial device).
    """

    def __init__(self, config: BridgeConfig, logger=None,
                 connect: Callable[[BridgeConfig], object] = open_connection) -> None:
        self.config = config
        self._log = logger if logger is not None else logging.getLogger(__name__)
        self._connect = connect
        self._conn = None
        self._next_connect_s = -math.inf
        self._connect_error: str | None = None
        self.state = BridgeState.WAITING_FOR_HEARTBEAT
        self.failure: str | None = None
        self._state_since_s: float | None = None
        self._start_s: float | None = None
        self._target_system = config.target_system
        self._target_component = config.target_component
        self._heartbeat_s: float | None = None
        self.vehicle_mode: int | None = None  # HEARTBEAT.custom_mode
        self.vehicle_armed = False
        self._landed_state: int | None = None
        self._attitude_xyzw = np.array([0.0, 0.0, 0.0, 1.0])
        self.uav_state: UavState | None = None
        self._uav_state_taken = True
        self._command_enu: NDArray[np.float64] | None = None
        self._command_s: float | None = None
        self._watchdog_engaged = False
        self._goal: NDArray[np.float64] | None = None
        self._pending: _Command | None = None
        self._takeoff_z: float | None = None
        self._next_heartbeat_s = -math.inf
        self._next_setpoint_s = -math.inf
        self.last_setpoint_enu: NDArray[np.float64] | None = None
        self._v_max = np.asarray(config.max_velocity_m_s, dtype=float)
        self._origin = np.asarray(config.local_origin_m, dtype=float)

    # --- inputs -------------------------------------------------------------------------

    def set_velocity_command(self, velocity_enu: ArrayLike, now_s: float) -> None:
        """The newest velocity reference (3,) in ENU [m/s]; ValueError if not finite.

        While tracking, it is sent at the next ``update`` rather than the next tick of the
        stream, which then goes on from there (the latency is one update, not one period).
        """
        velocity = np.asarray(velocity_enu, dtype=float)
        if velocity.shape != (frames.AXES,) or not np.all(np.isfinite(velocity)):
            raise ValueError(f'velocity_enu: expected 3 finite numbers, got {velocity_enu!r}')
        self._command_enu = velocity
        self._command_s = float(now_s)
        if self.state == BridgeState.TRACKING:
            self._next_setpoint_s = -math.inf  # a new command goes out at the next update

    def set_goal(self, goal_enu: ArrayLike | None) -> None:
        """The goal (3,) in ENU [m] ('at the goal' ends tracking); None: no goal."""
        if goal_enu is None:
            self._goal = None
            return
        goal = np.asarray(goal_enu, dtype=float)
        if goal.shape != (frames.AXES,) or not np.all(np.isfinite(goal)):
            raise ValueError(f'goal_enu: expected 3 finite numbers, got {goal_enu!r}')
        self._goal = goal

    def take_uav_state(self) -> UavState | None:
        """The newest vehicle state if it was not taken yet, else None (one per telemetry)."""
        if self._uav_state_taken:
            return None
        self._uav_state_taken = True
        return self.uav_state

    def close(self) -> None:
        """Close the connection; a later ``update`` opens it again."""
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    # --- the step -----------------------------------------------------------------------

    def update(self, now_s: float) -> BridgeState:
        """Read, advance the state machine, send what is due; return the state."""
        now_s = float(now_s)
        if self._start_s is None:
            self._start_s = now_s
            self._state_since_s = now_s
        if self._conn is None and now_s >= self._next_connect_s:
            self._open(now_s)
        if self._conn is not None:
            self._read(now_s)
        if self._conn is not None:  # a failed read closes it; the next update reopens it
            self._advance(now_s)
        if self._conn is not None:
            self._send_due(now_s)
        return self.state

    def _open(self, now_s: float) -> None:
        self._next_connect_s = now_s + self.config.heartbeat_period_s
        try:
            self._conn = self._connect(self.config)
        except (OSError, ValueError) as error:
            message = f'cannot open {self.config.connection!r}: {error}; retrying'
            if message != self._connect_error:  # say it once, not every retry
                self._log.error(message)
                self._connect_error = message
            return
        self._log.info(f'MAVLink connection {self.config.connection!r} open; waiting for '
                       f'the vehicle heartbeat')

    def _read(self, now_s: float) -> None:
        for _ in range(MAX_MESSAGES_PER_UPDATE):
            try:
                msg = self._conn.recv_msg()
            except OSError as error:
                self._log.error(f'MAVLink read failed: {error}; reopening the connection')
                self.close()
                return
            if msg is None:
                return
            self._handle(msg, now_s)

    def _handle(self, msg, now_s: float) -> None:
        kind = msg.get_type()
        if kind == 'BAD_DATA':
            return
        source = msg.get_srcSystem()
        if kind == 'HEARTBEAT':
            if not proto.is_autopilot_heartbeat(msg):
                return
            if self._target_system == 0:
                self._target_system = source
                self._log.info(f'vehicle: system {source}, component '
                               f'{msg.get_srcComponent()}')
            if source != self._target_system:
                return
            if self._target_component == 0:
                self._target_component = msg.get_srcComponent()
            self._heartbeat_s = now_s
            self.vehicle_mode = int(msg.custom_mode)
            self.vehicle_armed = proto.is_armed(msg.base_mode)
            return
        if self._target_system == 0 or source != self._target_system:
            return
        if kind == 'COMMAND_ACK':
            if self._pending is not None and msg.command == self._pending.command and (
                    getattr(msg, 'target_system', 0) in (0, self.config.system_id)):
                self._pending.result = int(msg.result)
        elif kind == 'LOCAL_POSITION_NED':
            try:
                local = proto.parse_local_position(msg)
            except ValueError:
                return
            self.uav_state = UavState(frames.ned_to_enu(local.position_ned) + self._origin,
                                      frames.ned_to_enu(local.velocity_ned),
                                      self._attitude_xyzw, now_s)
            self._uav_state_taken = False
        elif kind == 'ATTITUDE':
            angles = (msg.roll, msg.pitch, msg.yaw)
            if all(math.isfinite(a) for a in angles):
                self._attitude_xyzw = frames.euler_ned_frd_to_quaternion_enu_flu(*angles)
        elif kind == 'EXTENDED_SYS_STATE':
            self._landed_state = int(msg.landed_state)
        elif kind == 'STATUSTEXT':
            text = f'vehicle: {msg.text}'
            (self._log.warning if msg.severity <= _WARNING_SEVERITY else self._log.info)(text)

    # --- the state machine --------------------------------------------------------------

    def _enter(self, state: BridgeState, now_s: float, reason: str) -> None:
        if state == self.state:
            return
        text = f'{self.state.value} -> {state.value}: {reason}'
        if state in (BridgeState.FAILED, BridgeState.LINK_LOST):
            self._log.error(text)
        else:
            self._log.info(text)
        self.state = state
        self._state_since_s = now_s

    def _fail(self, now_s: float, reason: str) -> None:
        self.failure = reason
        self._pending = None
        self._enter(BridgeState.FAILED, now_s, reason)

    def _in_mode(self, main: int, sub: int | None = None) -> bool:
        if self.vehicle_mode is None:
            return False
        mode_main, mode_sub = proto.decode_px4_custom_mode(self.vehicle_mode)
        return mode_main == main and (sub is None or mode_sub == sub)

    def _advance(self, now_s: float) -> None:
        cfg, state = self.config, self.state
        if (self._heartbeat_s is not None and state != BridgeState.LINK_LOST
                and now_s - self._heartbeat_s > cfg.heartbeat_timeout_s):
            self._pending = None
            self._enter(BridgeState.LINK_LOST, now_s,
                        f'no vehicle heartbeat for {now_s - self._heartbeat_s:.1f} s '
                        f'(> {cfg.heartbeat_timeout_s} s)')
            return
        if state in FINAL_STATES:
            return
        if state == BridgeState.WAITING_FOR_HEARTBEAT:
            if self._heartbeat_s is not None:
                self._enter(BridgeState.STREAMING, now_s,
                            f'vehicle heartbeat (mode {proto.mode_name(self.vehicle_mode)}); '
                            f'streaming setpoints for {cfg.offboard_warmup_s} s')
            return
        if state in _OFFBOARD_FLIGHT:
            if not self._in_mode(Px4MainMode.OFFBOARD):
                self._fail(now_s, f'the vehicle left OFFBOARD (now '
                                  f'{proto.mode_name(self.vehicle_mode)}); not commanding it')
                return
            if not self.vehicle_armed:
                self._fail(now_s, 'the vehicle disarmed in flight')
                return
        if state == BridgeState.STREAMING:
            if now_s - self._state_since_s >= cfg.offboard_warmup_s:
                self._pending = _Command(mavlink.MAV_CMD_DO_SET_MODE,
                                         proto.set_mode_params(Px4MainMode.OFFBOARD),
                                         'switch to OFFBOARD')
                self._enter(BridgeState.OFFBOARD, now_s, 'requesting OFFBOARD')
        elif state == BridgeState.OFFBOARD:
            if self._run_command(now_s, self._in_mode(Px4MainMode.OFFBOARD)):
                self._pending = _Command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, proto.ARM,
                                         'arm')
                self._enter(BridgeState.ARMING, now_s, 'heartbeat confirms OFFBOARD; arming')
        elif state == BridgeState.ARMING:
            if self._run_command(now_s, self.vehicle_armed) and self.uav_state is not None:
                self._takeoff_z = float(self.uav_state.position_enu[2]) + cfg.takeoff_altitude_m
                self._enter(BridgeState.TAKEOFF, now_s,
                            f'armed; climbing to z = {self._takeoff_z:.2f} m (map)')
        elif state == BridgeState.TAKEOFF:
            if self.uav_state is not None and (self.uav_state.position_enu[2]
                                               >= self._takeoff_z - cfg.takeoff_tolerance_m):
                self._enter(BridgeState.TRACKING, now_s,
                            'at take-off altitude; following the velocity commands')
        elif state == BridgeState.TRACKING:
            if self._at_goal():
                self._enter(BridgeState.HOVER, now_s, 'at the goal; hovering')
        elif state == BridgeState.HOVER:
            if self._goal is not None and not self._at_goal(HOVER_EXIT_TOLERANCES):
                self._enter(BridgeState.TRACKING, now_s,
                            'away from the goal (it moved, or the vehicle drifted); tracking '
                            'again')
            elif cfg.land_at_goal and now_s - self._state_since_s >= cfg.hover_before_land_s:
                self._pending = _Command(mavlink.MAV_CMD_NAV_LAND, (), 'land')
                self._enter(BridgeState.LANDING, now_s, 'landing at the goal')
        elif state == BridgeState.LANDING:
            on_ground = self._landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
            if not self.vehicle_armed or on_ground:
                self._pending = None
                self._enter(BridgeState.LANDED, now_s, 'on the ground' if self.vehicle_armed
                            else 'landed and disarmed')
            else:
                self._run_command(now_s, self._in_mode(Px4MainMode.AUTO, Px4AutoSubMode.LAND))

    def _at_goal(self, tolerances: float = 1.0) -> bool:
        """Within ``tolerances`` goal tolerances of the goal."""
        return (self._goal is not None and self.uav_state is not None
                and float(np.linalg.norm(self.uav_state.position_enu - self._goal))
                <= tolerances * self.config.goal_tolerance_m)

    def _run_command(self, now_s: float, confirmed: bool) -> bool:
        """Serve the pending command; True once ``confirmed`` (by telemetry) holds.

        Sends it, reads its ACKs, resends it after a rejection or ``ack_timeout_s`` without an
        ACK, or when an accepted command is not confirmed within ``mode_confirm_timeout_s``;
        after ``1 + command_retries`` attempts the bridge fails with the reason.
        """
        command, cfg = self._pending, self.config
        if command is None:
            return confirmed
        if confirmed:
            self._pending = None
            return True
        if command.result is not None:
            result, command.result = command.result, None
            if result == mavlink.MAV_RESULT_ACCEPTED:
                if command.accepted_s is None:
                    command.accepted_s = now_s
            elif result != mavlink.MAV_RESULT_IN_PROGRESS:
                command.rejected = True
                command.accepted_s = None
                command.last_problem = proto.result_name(result)
                self._log.warning(f'{command.what}: refused ({command.last_problem}), '
                                  f'attempt {command.attempts} of {1 + cfg.command_retries}')
        if command.accepted_s is not None:
            if now_s - command.accepted_s < cfg.mode_confirm_timeout_s:
                return False
            command.accepted_s = None
            command.last_problem = 'accepted, but the heartbeat did not confirm it'
            self._log.warning(f'{command.what}: {command.last_problem} within '
                              f'{cfg.mode_confirm_timeout_s} s')
            due = True
        else:
            due = command.sent_s is None or now_s - command.sent_s >= cfg.ack_timeout_s
            if due and command.sent_s is not None and not command.rejected:
                command.last_problem = 'no COMMAND_ACK'
                self._log.warning(f'{command.what}: no COMMAND_ACK within '
                                  f'{cfg.ack_timeout_s} s')
        if not due or self._conn is None:
            return False
        if command.attempts >= 1 + cfg.command_retries:
            self._fail(now_s, f'{command.what} failed after {command.attempts} attempts '
                              f'({command.last_problem})')
            return False
        self._send(lambda mav: proto.command_long(
            mav, self._target_system, self._target_component, command.command, command.params,
            confirmation=command.attempts))
        command.attempts += 1
        command.sent_s = now_s
        command.rejected = False
        return False

    # --- output -------------------------------------------------------------------------

    def _setpoint_enu(self, now_s: float) -> NDArray[np.float64]:
        if self.state == BridgeState.TAKEOFF:
            return np.array([0.0, 0.0, self.config.takeoff_speed_m_s])
        if self.state != BridgeState.TRACKING:
            return np.zeros(frames.AXES)
        age = None if self._command_s is None else now_s - self._command_s
        if age is not None and age <= self.config.command_timeout_s:
            if self._watchdog_engaged:
                self._log.info('watchdog: velocity commands are fresh again; following them')
                self._watchdog_engaged = False
            return self._command_enu
        if not self._watchdog_engaged:
            why = ('no velocity command yet' if age is None
                   else f'the latest velocity command is {age:.2f} s old')
            self._log.warning(f'watchdog: {why} (> {self.config.command_timeout_s} s); '
                              f'streaming zero velocity (hover)')
            self._watchdog_engaged = True
        return np.zeros(frames.AXES)

    def _send_due(self, now_s: float) -> None:
        if now_s >= self._next_heartbeat_s:
            self._send(lambda mav: proto.heartbeat(mav, OWN_MAV_TYPE))
            self._next_heartbeat_s = _next_due(self._next_heartbeat_s,
                                               self.config.heartbeat_period_s, now_s)
        if self.state in _SILENT or now_s < self._next_setpoint_s:
            return
        velocity = np.clip(self._setpoint_enu(now_s), -self._v_max, self._v_max)
        self.last_setpoint_enu = velocity
        elapsed_s = now_s - self._start_s
        self._send(lambda mav: proto.velocity_setpoint(
            mav, elapsed_s, self._target_system, self._target_component,
            frames.enu_to_ned(velocity)))
        self._next_setpoint_s = _next_due(self._next_setpoint_s,
                                          self.config.setpoint_period_s, now_s)

    def _send(self, build: Callable[[mavlink.MAVLink], object]) -> None:
        """Build a message with the connection's packer and send it (if still connected)."""
        if self._conn is None:
            return
        try:
            self._conn.mav.send(build(self._conn.mav))
        except OSError as error:
            self._log.error(f'MAVLink write failed: {error}; reopening the connection')
            self.close()


def _next_due(previous_s: float, period_s: float, now_s: float) -> float:
    """The next deadline of a periodic send: on the grid, or one period from now if late."""
    following = previous_s + period_s
    return following if following > now_s else now_s + period_s
