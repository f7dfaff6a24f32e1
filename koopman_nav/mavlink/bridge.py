"""
MavlinkBridge: flies a PX4 vehicle in OFFBOARD, driven by ``update``.

The bridge owns one pymavlink connection and does nothing on its own: every call of
``update(now_s)`` reads what has arrived (never blocking), advances the mission state machine,
and sends our HEARTBEAT and the setpoint when they are due. Time is whatever clock the caller
passes, so the tests step it deterministically and the ROS node calls it from a timer.

Mission (each transition logged once; ``state`` holds the :class:`BridgeState`)::

    waiting_for_heartbeat -> streaming -> offboard -> arming -> takeoff -> tracking
        -> hover (at the goal) [-> landing -> landed]
    any state -> exiting -> exited      (request_exit: PX4 left in Hold or Land)

* ``streaming``: zero-velocity setpoints for ``offboard_warmup_s`` (PX4 refuses to arm in
  OFFBOARD without a stream).
* ``offboard`` and ``arming``: MAV_CMD_DO_SET_MODE (OFFBOARD) and MAV_CMD_COMPONENT_ARM_DISARM,
  each checked by its COMMAND_ACK, resent up to ``command_retries`` times, and confirmed by the
  vehicle's HEARTBEAT. Arming refused as TEMPORARILY_REJECTED (PX4's first seconds after boot)
  is retried with a doubling pause until ``arm_timeout_s``.
* ``takeoff``: a position setpoint that climbs at ``takeoff_speed_m_s`` to ``map`` altitude
  ``takeoff_altitude_m`` above the arming point.
* ``tracking``: the latest velocity command is streamed. A command older than
  ``command_timeout_s`` (the watchdog) or slower than ``hold_below_speed_m_s`` (the planner's
  own hold) becomes a position hold where the hold began: zero velocity is no hover on PX4.
* ``hover``: a position hold at the goal; with ``land_at_goal`` MAV_CMD_NAV_LAND after
  ``hover_before_land_s`` (``landing``), ``landed`` once the vehicle disarms or is on the
  ground.
* ``link_lost`` (no vehicle HEARTBEAT for ``heartbeat_timeout_s``) and ``failed`` (a command
  refused for good, the vehicle left OFFBOARD or disarmed in flight) are final; the bridge
  keeps streaming its hold, so a vehicle that still listens holds still.
* ``exiting``: PX4 is switched to ``on_exit`` (Hold or Land) and the hold is streamed until its
  HEARTBEAT shows that mode; then ``exited`` (silent), so PX4 never meets its offboard-loss
  failsafe when the bridge stops.
"""

from __future__ import annotations

from collections.abc import Callable
import logging
import math

from koopman_nav.mavlink import frames
from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.bridge_types import (_EXIT_MODES, _OFFBOARD_FLIGHT, _SILENT, BridgeState,
                                              FINAL_STATES, open_connection, Setpoint, UavState)
from koopman_nav.mavlink.commands import _Command, CommandService
from koopman_nav.mavlink.config import BridgeConfig
from koopman_nav.mavlink.protocol import mavlink, Px4AutoSubMode, Px4MainMode
from koopman_nav.mavlink.telemetry import TelemetryHandling
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['BridgeState', 'FINAL_STATES', 'MavlinkBridge', 'open_connection', 'Setpoint',
           'UavState']

# We announce ourselves as a ground station: PX4 sends STATUSTEXT (e.g. "Failsafe activated")
# only to links whose peer sent a GCS heartbeat (observed on PX4 v1.14 SITL).
OWN_MAV_TYPE = mavlink.MAV_TYPE_GCS
# Hover ends (tracking again) only beyond this many goal tolerances from the goal: a vehicle
# that overshoots a little while braking at the goal keeps hovering instead of chattering.
HOVER_EXIT_TOLERANCES = 2.0


class MavlinkBridge(TelemetryHandling, CommandService):
    """
    The PX4 offboard bridge; see the module docstring for the mission.

    Public API: ``update(now_s)``, ``set_velocity_command(velocity_enu, now_s)``,
    ``set_goal(goal_enu)``, ``take_uav_state()``, ``request_exit(now_s)``, ``close()``;
    read-only ``state``, ``failure``, ``uav_state``, ``last_setpoint``, ``vehicle_mode``,
    ``vehicle_armed``, ``home_enu`` and ``vehicle_parameters``.

    Args:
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
        self._yaw_enu: float | None = None  # the vehicle's heading from ATTITUDE
        self.uav_state: UavState | None = None
        self._uav_state_taken = True
        self._command_enu: NDArray[np.float64] | None = None
        self._command_s: float | None = None
        self._hold_map: NDArray[np.float64] | None = None  # where the current hold began
        self._hold_reason: str | None = None
        self._goal: NDArray[np.float64] | None = None
        self._pending: _Command | None = None
        self._takeoff_from: NDArray[np.float64] | None = None
        self._takeoff_z: float | None = None
        self._heading_enu: float | None = None  # the heading the setpoints command
        self._next_heartbeat_s = -math.inf
        self._next_setpoint_s = -math.inf
        self._exit_deadline_s: float | None = None
        self._status_text: tuple[str, float] | None = None  # the newest STATUSTEXT, its time
        self._unhealthy: list[str] = []  # SYS_STATUS: enabled sensors not healthy
        self._parameters_requested = False
        self.vehicle_parameters: dict[str, float | int] = {}
        self.home_enu: NDArray[np.float64] | None = None
        self.last_setpoint: Setpoint | None = None
        self._v_max = np.asarray(config.max_velocity_m_s, dtype=float)
        self._origin = np.asarray(config.local_origin_m, dtype=float)

    # --- inputs -------------------------------------------------------------------------

    def set_velocity_command(self, velocity_enu: ArrayLike, now_s: float) -> None:
        """
        Set the newest velocity reference (3,) in ENU [m/s]; ValueError if not finite.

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
        """Set the goal (3,) in ENU [m] ('at the goal' ends tracking); None: no goal."""
        if goal_enu is None:
            self._goal = None
            return
        goal = np.asarray(goal_enu, dtype=float)
        if goal.shape != (frames.AXES,) or not np.all(np.isfinite(goal)):
            raise ValueError(f'goal_enu: expected 3 finite numbers, got {goal_enu!r}')
        self._goal = goal

    def take_uav_state(self) -> UavState | None:
        """Return the newest vehicle state if not taken yet, else None (one per telemetry)."""
        if self._uav_state_taken:
            return None
        self._uav_state_taken = True
        return self.uav_state

    def request_exit(self, now_s: float) -> None:
        """
        Hand the vehicle over before stopping.

        In flight, switch PX4 to ``on_exit`` (Hold or Land) and keep holding until its
        HEARTBEAT confirms it; keep calling ``update`` until ``exit_done``. On the ground, or
        with no link, the bridge exits at once.
        """
        now_s = float(now_s)
        if self.state in (BridgeState.EXITING, BridgeState.EXITED):
            return
        in_offboard = self._in_mode(Px4MainMode.OFFBOARD)
        if self._conn is None or self._heartbeat_s is None or not (
                self.vehicle_armed and in_offboard):
            self._pending = None
            why = ('no vehicle link' if self._conn is None or self._heartbeat_s is None
                   else 'the vehicle is not flying in OFFBOARD (now '
                        f'{proto.mode_name(self.vehicle_mode or 0)}, armed '
                        f'{self.vehicle_armed}): nothing to hand over')
            self._enter(BridgeState.EXITED, now_s, why)
            return
        self._begin_hold(f'exiting: {self.config.on_exit}')
        main, sub = _EXIT_MODES[self.config.on_exit]
        if self.config.on_exit == 'land':
            self._pending = _Command(mavlink.MAV_CMD_NAV_LAND, (), 'land at exit')
        else:
            self._pending = _Command(mavlink.MAV_CMD_DO_SET_MODE,
                                     proto.set_mode_params(main, sub), 'switch to Hold')
        self._exit_deadline_s = now_s + self.config.exit_timeout_s
        target = proto.mode_name(proto.encode_px4_custom_mode(main, sub))
        self._enter(BridgeState.EXITING, now_s, f'stopping: handing the vehicle to PX4 {target}')

    def set_logger(self, logger) -> None:
        """Log to ``logger`` from now on (e.g. a console logger once ROS is shut down)."""
        self._log = logger

    @property
    def exit_done(self) -> bool:
        """Whether ``request_exit`` has finished (PX4 confirmed the mode, or it timed out)."""
        return self.state == BridgeState.EXITED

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
        self._pending = None
        if self.state == BridgeState.EXITING:
            self._log.error(f'exit: {reason}; PX4 will take its own failsafe')
            self._enter(BridgeState.EXITED, now_s, reason)
            return
        self.failure = reason
        self._begin_hold('failed')
        self._enter(BridgeState.FAILED, now_s, reason)

    def _in_mode(self, main: int, sub: int | None = None) -> bool:
        if self.vehicle_mode is None:
            return False
        mode_main, mode_sub = proto.decode_px4_custom_mode(self.vehicle_mode)
        return mode_main == main and (sub is None or mode_sub == sub)

    def _begin_hold(self, reason: str) -> None:
        """Hold where the vehicle is now (kept until the hold ends)."""
        if self._hold_map is None and self.uav_state is not None:
            self._hold_map = self.uav_state.position_enu.copy()
            self._hold_reason = reason

    def _end_hold(self) -> None:
        self._hold_map = None
        self._hold_reason = None

    def _advance(self, now_s: float) -> None:
        cfg, state = self.config, self.state
        ended = (BridgeState.LINK_LOST, BridgeState.EXITED)
        if (self._heartbeat_s is not None and state not in ended
                and now_s - self._heartbeat_s > cfg.heartbeat_timeout_s):
            self._pending = None
            reason = (f'no vehicle heartbeat for {now_s - self._heartbeat_s:.1f} s '
                      f'(> {cfg.heartbeat_timeout_s} s)')
            if state == BridgeState.EXITING:
                self._enter(BridgeState.EXITED, now_s, reason)
            else:
                self.failure = reason
                self._begin_hold('link lost')
                self._enter(BridgeState.LINK_LOST, now_s, reason)
            return
        if self._heartbeat_s is not None and not self._parameters_requested:
            self._request_parameters()
        if state == BridgeState.EXITING:
            self._advance_exit(now_s)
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
        assert self._state_since_s is not None  # set by the first update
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
                self._takeoff_from = self.uav_state.position_enu.copy()
                self._takeoff_z = cfg.takeoff_altitude_m
                self._heading_enu = self._initial_heading()
                self._enter(BridgeState.TAKEOFF, now_s,
                            f'armed at {np.round(self._takeoff_from, 2).tolist()} m (map); '
                            f'climbing to z = {self._takeoff_z:.2f} m (map)')
        elif state == BridgeState.TAKEOFF:
            assert self._takeoff_z is not None  # set when arming began the take-off
            if self.uav_state is not None and (self.uav_state.position_enu[2]
                                               >= self._takeoff_z - cfg.takeoff_tolerance_m):
                self._enter(BridgeState.TRACKING, now_s,
                            'at take-off altitude; following the velocity commands')
        elif state == BridgeState.TRACKING:
            if self._at_goal():
                self._end_hold()
                self._begin_hold('at the goal')
                self._enter(BridgeState.HOVER, now_s, 'at the goal; holding position')
        elif state == BridgeState.HOVER:
            if self._goal is not None and not self._at_goal(HOVER_EXIT_TOLERANCES):
                self._end_hold()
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

    def _advance_exit(self, now_s: float) -> None:
        main, sub = _EXIT_MODES[self.config.on_exit]
        confirmed = self._in_mode(main, sub) or not self.vehicle_armed
        if self._run_command(now_s, confirmed):
            self._enter(BridgeState.EXITED, now_s,
                        f'PX4 confirms {proto.mode_name(self.vehicle_mode)} (armed '
                        f'{self.vehicle_armed})')
        elif (self.state == BridgeState.EXITING and self._exit_deadline_s is not None
              and now_s >= self._exit_deadline_s):  # request_exit set the deadline
            self._pending = None
            self._log.error(f'PX4 did not confirm {self.config.on_exit} within '
                            f'{self.config.exit_timeout_s} s (mode '
                            f'{proto.mode_name(self.vehicle_mode or 0)}); it takes its own '
                            f'failsafe')
            self._enter(BridgeState.EXITED, now_s, 'exit timed out')

    def _initial_heading(self) -> float | None:
        cfg = self.config
        if cfg.yaw_mode == 'fixed':
            return math.radians(cfg.yaw_deg)
        return self._yaw_enu if self._yaw_enu is not None else 0.0

    def _at_goal(self, tolerances: float = 1.0) -> bool:
        """Within ``tolerances`` goal tolerances of the goal."""
        return (self._goal is not None and self.uav_state is not None
                and float(np.linalg.norm(self.uav_state.position_enu - self._goal))
                <= tolerances * self.config.goal_tolerance_m)

    # --- output -------------------------------------------------------------------------

    def _hold(self, reason: str) -> Setpoint:
        self._begin_hold(reason)
        if self._hold_map is None:  # no position yet: nothing better than zero velocity
            return Setpoint('velocity', np.zeros(frames.AXES), self._heading_enu)
        return Setpoint('position', self._hold_map, self._heading_enu)

    def _setpoint(self, now_s: float) -> Setpoint:
        state, cfg = self.state, self.config
        if state == BridgeState.TAKEOFF:
            # Set by the first update, and when arming began the take-off.
            assert (self._state_since_s is not None and self._takeoff_from is not None
                    and self._takeoff_z is not None)
            climbed = cfg.takeoff_speed_m_s * (now_s - self._state_since_s)
            start_z = float(self._takeoff_from[2])
            z = (min(self._takeoff_z, start_z + climbed) if self._takeoff_z >= start_z
                 else max(self._takeoff_z, start_z - climbed))
            target = np.array([self._takeoff_from[0], self._takeoff_from[1], z])
            return Setpoint('position', target, self._heading_enu)
        if state in (BridgeState.HOVER, BridgeState.EXITING, BridgeState.FAILED,
                     BridgeState.LINK_LOST):
            return self._hold(state.value)
        if state != BridgeState.TRACKING:
            return Setpoint('velocity', np.zeros(frames.AXES), self._heading_enu)
        age = None if self._command_s is None else now_s - self._command_s
        if age is None or age > cfg.command_timeout_s:
            if self._hold_reason != 'watchdog':
                self._end_hold()
                why = ('no velocity command yet' if age is None
                       else f'the latest velocity command is {age:.2f} s old')
                self._log.warning(f'watchdog: {why} (> {cfg.command_timeout_s} s); holding '
                                  f'position')
            return self._hold('watchdog')
        assert self._command_enu is not None  # set with _command_s
        if float(np.linalg.norm(self._command_enu)) < cfg.hold_below_speed_m_s:
            if self._hold_reason != 'planner':
                self._end_hold()
            return self._hold('planner')
        if self._hold_reason is not None:
            if self._hold_reason == 'watchdog':
                self._log.info('watchdog: velocity commands are fresh again; following them')
            self._end_hold()
        velocity = np.clip(self._command_enu, -self._v_max, self._v_max)
        if cfg.yaw_mode == 'velocity' and float(np.hypot(*velocity[:2])) >= (
                cfg.yaw_min_speed_m_s):
            self._heading_enu = math.atan2(velocity[1], velocity[0])
        return Setpoint('velocity', velocity, self._heading_enu)

    def _send_due(self, now_s: float) -> None:
        if now_s >= self._next_heartbeat_s:
            self._send(lambda mav: proto.heartbeat(mav, OWN_MAV_TYPE))
            self._next_heartbeat_s = _next_due(self._next_heartbeat_s,
                                               self.config.heartbeat_period_s, now_s)
        if self.state in _SILENT or now_s < self._next_setpoint_s:
            return
        setpoint = self._setpoint(now_s)
        if setpoint.kind == 'velocity':
            setpoint = Setpoint('velocity', np.clip(setpoint.vector_enu, -self._v_max,
                                                    self._v_max), setpoint.yaw_enu)
        self.last_setpoint = setpoint
        assert self._start_s is not None  # set by the first update
        elapsed_s = now_s - self._start_s
        yaw_ned = None if setpoint.yaw_enu is None else frames.yaw_enu_to_ned(setpoint.yaw_enu)
        if setpoint.kind == 'position':
            position_ned = frames.enu_to_ned(setpoint.vector_enu - self._origin)
            self._send(lambda mav: proto.position_setpoint(
                mav, elapsed_s, self._target_system, self._target_component, position_ned,
                0.0 if yaw_ned is None else yaw_ned))
        else:
            self._send(lambda mav: proto.velocity_setpoint(
                mav, elapsed_s, self._target_system, self._target_component,
                frames.enu_to_ned(setpoint.vector_enu), yaw_ned))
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
    """Return the next deadline of a periodic send: on the grid, or a period from now if late."""
    following = previous_s + period_s
    return following if following > now_s else now_s + period_s
