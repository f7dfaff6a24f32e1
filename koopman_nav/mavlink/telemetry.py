"""
Reading the vehicle's messages into the bridge's state.

HEARTBEAT, COMMAND_ACK, position, attitude, landed state, home, SYS_STATUS, PARAM_VALUE
and STATUSTEXT.

:class:`TelemetryHandling` is a part of :class:`koopman_nav.mavlink.bridge.MavlinkBridge` (it
writes the bridge's view of the vehicle).
"""

from __future__ import annotations

from collections.abc import Callable
import functools
import math
from typing import Any, TYPE_CHECKING

from koopman_nav.mavlink import frames
from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.bridge_types import UavState
from koopman_nav.mavlink.protocol import mavlink
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from koopman_nav.mavlink.commands import _Command
    from koopman_nav.mavlink.config import BridgeConfig

MAX_MESSAGES_PER_UPDATE = 2000  # bound on the reads of one update (a flood cannot stall it)
_WARNING_SEVERITY = mavlink.MAV_SEVERITY_WARNING  # STATUSTEXT at or below: logged as warnings


class TelemetryHandling:
    """What arrives from the vehicle; mixed into the bridge."""

    if TYPE_CHECKING:  # the bridge's state this mixin reads and writes (set in its __init__)
        config: BridgeConfig
        _log: Any
        _conn: Any
        _target_system: int
        _target_component: int
        _heartbeat_s: float | None
        vehicle_mode: int | None
        vehicle_armed: bool
        _landed_state: int | None
        _attitude_xyzw: NDArray[np.float64]
        _yaw_enu: float | None
        uav_state: UavState | None
        _uav_state_taken: bool
        _pending: _Command | None
        _status_text: tuple[str, float] | None
        _unhealthy: list[str]
        _parameters_requested: bool
        vehicle_parameters: dict[str, float | int]
        home_enu: NDArray[np.float64] | None
        _origin: NDArray[np.float64]

        def close(self) -> None: ...  # noqa: D102, E704 (the bridge's)

        def _send(self, build: Callable[[Any], object]) -> None: ...  # noqa: E704 (the bridge's)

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
                self._yaw_enu = frames.yaw_ned_to_enu(msg.yaw)
        elif kind == 'EXTENDED_SYS_STATE':
            self._landed_state = int(msg.landed_state)
        elif kind == 'HOME_POSITION':
            try:
                home = frames.ned_to_enu(proto.parse_home_position(msg).position_ned)
            except ValueError:
                return
            home = home + self._origin
            if self.home_enu is None or np.linalg.norm(home - self.home_enu) > (
                    self.config.takeoff_tolerance_m):
                self._log.info(f'vehicle home at {np.round(home, 2).tolist()} m (map)')
            self.home_enu = home
        elif kind == 'SYS_STATUS':
            self._unhealthy = proto.unhealthy_sensors(msg)
        elif kind == 'PARAM_VALUE':
            name = proto.param_name(msg)
            if name in self.config.vehicle_parameters and name not in self.vehicle_parameters:
                value = proto.param_value(msg)
                self.vehicle_parameters[name] = value
                self._log.info(f'vehicle parameter {name} = {value}')
                self._check_parameter(name, value)
        elif kind == 'STATUSTEXT':
            text = msg.text.decode(errors='replace') if isinstance(msg.text, bytes) else msg.text
            self._status_text = (text, now_s)
            # Two call sites: rclpy's logger refuses one site with two severities.
            if msg.severity <= _WARNING_SEVERITY:
                self._log.warning(f'vehicle: {text}')
            else:
                self._log.info(f'vehicle: {text}')

    def _check_parameter(self, name: str, value: float | int) -> None:
        if name == 'COM_OF_LOSS_T' and value <= self.config.command_timeout_s:
            self._log.warning(f'COM_OF_LOSS_T = {value} s is not above command_timeout_s = '
                              f'{self.config.command_timeout_s} s: PX4 may fail safe before '
                              f'the watchdog holds')

    def _request_parameters(self) -> None:
        self._parameters_requested = True
        for name in self.config.vehicle_parameters:
            self._send(functools.partial(_param_request, target=(self._target_system,
                                                                 self._target_component),
                                         name=name))


def _param_request(mav: Any, target: tuple[int, int], name: str) -> Any:
    """Build the PARAM_REQUEST_READ of ``name`` (by name: index -1) for ``target``."""
    return mav.param_request_read_encode(target[0], target[1], name.encode(), -1)
