"""
MAVLink 2 constants, PX4 mode encoding and message builders and parsers, as pure functions.

Every number comes from pymavlink's generated MAVLink enums or from PX4's
``src/modules/commander/px4_custom_mode.h``; nothing here does I/O. Builders take a pymavlink
``MAVLink`` object (which only packs) and return the message; parsers take a received message.

Facts relied on (see docs/px4.md for the sources):

* ``SET_POSITION_TARGET_LOCAL_NED`` with ``MAV_FRAME_LOCAL_NED`` and a type mask that ignores
  position, acceleration, yaw and yaw rate but none of vx, vy, vz is PX4's velocity setpoint
  (mask 3527); PX4 drops a whole group when any of its bits is set, so all three velocity
  components are always sent.
* PX4 custom modes: HEARTBEAT.custom_mode is the union {uint16 reserved; uint8 main_mode;
  uint8 sub_mode}, i.e. the main mode in bits 16-23 and the sub mode in bits 24-31;
  OFFBOARD is main mode 6. ``MAV_CMD_DO_SET_MODE`` takes param1 = MAV_MODE_FLAG_CUSTOM_MODE_
  ENABLED, param2 = main mode, param3 = sub mode.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import math
import os
import struct

# pymavlink chooses the wire protocol from this variable when a dialect is loaded; PX4 speaks
# MAVLink 2, so it is set before pymavlink is imported (and before any dialect is loaded).
os.environ['MAVLINK20'] = '1'

import numpy as np  # noqa: E402
from numpy.typing import ArrayLike, NDArray  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

DIALECT = 'common'  # PX4 speaks 'development', a superset; unknown messages are skipped

# --- SET_POSITION_TARGET_LOCAL_NED ----------------------------------------------------------
POSITION_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
VELOCITY_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                   | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
ACCELERATION_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AY_IGNORE
                       | mavlink.POSITION_TARGET_TYPEMASK_AZ_IGNORE)
YAW_IGNORE = (mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
              | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
YAW_RATE_IGNORE = mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
# vx, vy, vz used; position, acceleration (and force), yaw and yaw rate ignored: 3527.
VELOCITY_ONLY_TYPE_MASK = POSITION_IGNORE | ACCELERATION_IGNORE | YAW_IGNORE
# vx, vy, vz and yaw used (the vehicle turns to the commanded heading): 2503.
VELOCITY_YAW_TYPE_MASK = POSITION_IGNORE | ACCELERATION_IGNORE | YAW_RATE_IGNORE
# x, y, z and yaw used: a position setpoint (PX4's position loop holds it): 2552.
POSITION_YAW_TYPE_MASK = VELOCITY_IGNORE | ACCELERATION_IGNORE | YAW_RATE_IGNORE
SETPOINT_FRAME = mavlink.MAV_FRAME_LOCAL_NED
_SETPOINT_GROUPS = POSITION_IGNORE | VELOCITY_IGNORE | ACCELERATION_IGNORE
_UINT32_MODULUS = 1 << 32  # time_boot_ms is a uint32 that wraps
MILLISECONDS_PER_SECOND = 1000.0
COMMAND_PARAMS = 7  # COMMAND_LONG param1..param7


class Px4MainMode(enum.IntEnum):
    """PX4_CUSTOM_MAIN_MODE of px4_custom_mode.h."""

    MANUAL = 1
    ALTCTL = 2
    POSCTL = 3
    AUTO = 4
    ACRO = 5
    OFFBOARD = 6
    STABILIZED = 7
    RATTITUDE = 8


class Px4AutoSubMode(enum.IntEnum):
    """PX4_CUSTOM_SUB_MODE_AUTO of px4_custom_mode.h (sub modes of main mode AUTO)."""

    READY = 1
    TAKEOFF = 2
    LOITER = 3
    MISSION = 4
    RTL = 5
    LAND = 6


_MAIN_MODE_SHIFT = 16  # custom_mode bits 16-23: main_mode (after the uint16 'reserved')
_SUB_MODE_SHIFT = 24   # custom_mode bits 24-31: sub_mode
_BYTE = 0xFF


def encode_px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode of a PX4 main mode and sub mode."""
    return ((int(main_mode) & _BYTE) << _MAIN_MODE_SHIFT) | (
        (int(sub_mode) & _BYTE) << _SUB_MODE_SHIFT)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    """(main_mode, sub_mode) of a PX4 HEARTBEAT.custom_mode."""
    return ((int(custom_mode) >> _MAIN_MODE_SHIFT) & _BYTE,
            (int(custom_mode) >> _SUB_MODE_SHIFT) & _BYTE)


def mode_name(custom_mode: int | None) -> str:
    """Return a readable name of a PX4 custom mode, e.g. 'OFFBOARD' ('unknown' for None)."""
    if custom_mode is None:  # no HEARTBEAT yet
        return 'unknown'
    main, sub = decode_px4_custom_mode(custom_mode)
    try:
        name = Px4MainMode(main).name
    except ValueError:
        return f'main mode {main}'
    if main == Px4MainMode.AUTO and sub:
        try:
            return f'{name}.{Px4AutoSubMode(sub).name}'
        except ValueError:
            return f'{name}.{sub}'
    return name


def is_velocity_setpoint(type_mask: int, coordinate_frame: int) -> bool:
    """
    Tell whether PX4 takes a SET_POSITION_TARGET_LOCAL_NED as a velocity setpoint.

    A pure local-NED velocity setpoint: the local NED frame, no velocity bit set, every
    position and acceleration bit set.
    """
    groups = int(type_mask) & _SETPOINT_GROUPS
    return (int(coordinate_frame) == SETPOINT_FRAME
            and groups == POSITION_IGNORE | ACCELERATION_IGNORE)


def is_position_setpoint(type_mask: int, coordinate_frame: int) -> bool:
    """
    Tell whether PX4 takes a SET_POSITION_TARGET_LOCAL_NED as a position setpoint.

    A pure local-NED position setpoint: the local NED frame, no position bit set, every
    velocity and acceleration bit set.
    """
    groups = int(type_mask) & _SETPOINT_GROUPS
    return (int(coordinate_frame) == SETPOINT_FRAME
            and groups == VELOCITY_IGNORE | ACCELERATION_IGNORE)


def uses_yaw(type_mask: int) -> bool:
    """Whether a setpoint's yaw field is used (its YAW_IGNORE bit is clear)."""
    return not int(type_mask) & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE


def time_boot_ms(elapsed_s: float) -> int:
    """Convert seconds since start to a MAVLink boot time in ms (uint32, wrapping)."""
    return int(round(elapsed_s * MILLISECONDS_PER_SECOND)) % _UINT32_MODULUS


def _finite3(vector: ArrayLike, name: str) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in np.asarray(vector, dtype=float))
    if not all(math.isfinite(c) for c in (x, y, z)):
        raise ValueError(f'{name}: expected finite values, got {(x, y, z)}')
    return x, y, z


def velocity_setpoint(mav: mavlink.MAVLink, elapsed_s: float, target_system: int,
                      target_component: int, velocity_ned: ArrayLike,
                      yaw_ned: float | None = None
                      ) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """
    Build a SET_POSITION_TARGET_LOCAL_NED velocity setpoint.

    A velocity (3,) [m/s] in MAV_FRAME_LOCAL_NED, with the heading ``yaw_ned`` [rad] when
    given (else yaw is left to PX4).
    """
    vx, vy, vz = _finite3(velocity_ned, 'velocity_ned')
    mask, yaw = ((VELOCITY_ONLY_TYPE_MASK, 0.0) if yaw_ned is None
                 else (VELOCITY_YAW_TYPE_MASK, _finite_yaw(yaw_ned)))
    return mav.set_position_target_local_ned_encode(
        time_boot_ms(elapsed_s), target_system, target_component, SETPOINT_FRAME,
        mask, 0.0, 0.0, 0.0, vx, vy, vz, 0.0, 0.0, 0.0, yaw, 0.0)


def position_setpoint(mav: mavlink.MAVLink, elapsed_s: float, target_system: int,
                      target_component: int, position_ned: ArrayLike, yaw_ned: float
                      ) -> mavlink.MAVLink_set_position_target_local_ned_message:
    """
    Build a SET_POSITION_TARGET_LOCAL_NED position setpoint.

    A position (3,) [m] in MAV_FRAME_LOCAL_NED and the heading ``yaw_ned`` [rad]; PX4's
    position loop holds it (a zero velocity does not).
    """
    x, y, z = _finite3(position_ned, 'position_ned')
    return mav.set_position_target_local_ned_encode(
        time_boot_ms(elapsed_s), target_system, target_component, SETPOINT_FRAME,
        POSITION_YAW_TYPE_MASK, x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, _finite_yaw(yaw_ned),
        0.0)


def _finite_yaw(yaw: float) -> float:
    yaw = float(yaw)
    if not math.isfinite(yaw):
        raise ValueError(f'yaw_ned: expected a finite angle, got {yaw}')
    return yaw


def heartbeat(mav: mavlink.MAVLink, mav_type: int) -> mavlink.MAVLink_heartbeat_message:
    """HEARTBEAT of a component that is not an autopilot (a GCS or companion computer)."""
    return mav.heartbeat_encode(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                mavlink.MAV_STATE_ACTIVE)


def command_long(mav: mavlink.MAVLink, target_system: int, target_component: int,
                 command: int, params: tuple[float, ...], confirmation: int = 0
                 ) -> mavlink.MAVLink_command_long_message:
    """COMMAND_LONG with up to seven parameters (the rest 0); ``confirmation`` counts resends."""
    padded = tuple(float(p) for p in params) + (0.0,) * (COMMAND_PARAMS - len(params))
    if len(padded) != COMMAND_PARAMS:
        raise ValueError(f'params: at most {COMMAND_PARAMS}, got {len(params)}')
    return mav.command_long_encode(target_system, target_component, command, confirmation,
                                   *padded)


def set_mode_params(main_mode: int, sub_mode: int = 0) -> tuple[float, ...]:
    """MAV_CMD_DO_SET_MODE parameters selecting a PX4 custom mode."""
    return (float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(main_mode), float(sub_mode))


ARM = (1.0,)  # MAV_CMD_COMPONENT_ARM_DISARM param1: 1 arms
HOLD_MODE = (Px4MainMode.AUTO, Px4AutoSubMode.LOITER)  # PX4's Hold mode


def is_armed(base_mode: int) -> bool:
    """Whether a HEARTBEAT.base_mode says the vehicle is armed."""
    return bool(int(base_mode) & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)


def is_autopilot_heartbeat(msg) -> bool:
    """Whether a HEARTBEAT comes from an autopilot (not a GCS or another companion)."""
    return (msg.get_type() == 'HEARTBEAT' and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
            and msg.type != mavlink.MAV_TYPE_GCS)


def result_name(result: int) -> str:
    """Return the MAV_RESULT name of a COMMAND_ACK result, e.g. 'MAV_RESULT_DENIED'."""
    entry = mavlink.enums['MAV_RESULT'].get(int(result))
    return entry.name if entry is not None else f'MAV_RESULT {result}'


def param_value(msg) -> float | int:
    """
    Return the value of a PARAM_VALUE, integer types unpacked.

    Integer types are bit-packed into its float field (the MAVLink parameter protocol's
    bytewise encoding, which PX4 uses).
    """
    kind = int(msg.param_type)
    if kind in _PARAM_INTEGER_FORMATS:
        raw = struct.pack('<f', float(msg.param_value))
        return struct.unpack(_PARAM_INTEGER_FORMATS[kind], raw[:struct.calcsize(
            _PARAM_INTEGER_FORMATS[kind])])[0]
    return float(msg.param_value)


def param_name(msg) -> str:
    """Return the name of a PARAM_VALUE (pymavlink may hand bytes or str, NUL-padded)."""
    name = msg.param_id
    if isinstance(name, bytes):
        name = name.decode('ascii', errors='replace')
    return name.rstrip('\x00')


def param_float_field(value: float | int, param_type: int) -> float:
    """PARAM_VALUE's float field carrying ``value`` of ``param_type`` (bytewise for integers)."""
    kind = int(param_type)
    if kind in _PARAM_INTEGER_FORMATS:
        fmt = _PARAM_INTEGER_FORMATS[kind]
        raw = struct.pack(fmt, int(value)).ljust(4, b'\x00')
        return struct.unpack('<f', raw)[0]
    return float(value)


_PARAM_INTEGER_FORMATS = {
    mavlink.MAV_PARAM_TYPE_UINT8: '<B', mavlink.MAV_PARAM_TYPE_INT8: '<b',
    mavlink.MAV_PARAM_TYPE_UINT16: '<H', mavlink.MAV_PARAM_TYPE_INT16: '<h',
    mavlink.MAV_PARAM_TYPE_UINT32: '<I', mavlink.MAV_PARAM_TYPE_INT32: '<i',
}


def unhealthy_sensors(msg) -> list[str]:
    """Return the MAV_SYS_STATUS_SENSOR names a SYS_STATUS reports enabled but not healthy."""
    enabled = int(msg.onboard_control_sensors_enabled)
    healthy = int(msg.onboard_control_sensors_health)
    bad = enabled & ~healthy
    names = []
    for bit, entry in mavlink.enums['MAV_SYS_STATUS_SENSOR'].items():
        if bit & bad and bit & (bit - 1) == 0:
            names.append(entry.name.replace('MAV_SYS_STATUS_', ''))
    return names


@dataclass(frozen=True)
class HomePosition:
    """HOME_POSITION's local part: where home lies in PX4's local NED frame [m]."""

    position_ned: NDArray[np.float64]


def parse_home_position(msg) -> HomePosition:
    """Return the local NED position of a HOME_POSITION; ValueError if not finite."""
    position = np.array([msg.x, msg.y, msg.z], dtype=float)
    if not np.all(np.isfinite(position)):
        raise ValueError('HOME_POSITION: non-finite local position')
    return HomePosition(position)


@dataclass(frozen=True)
class LocalPosition:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] in NED."""

    position_ned: NDArray[np.float64]
    velocity_ned: NDArray[np.float64]


def parse_local_position(msg) -> LocalPosition:
    """Return the NED position and velocity of a LOCAL_POSITION_NED; ValueError if not finite."""
    position = np.array([msg.x, msg.y, msg.z], dtype=float)
    velocity = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    if not (np.all(np.isfinite(position)) and np.all(np.isfinite(velocity))):
        raise ValueError('LOCAL_POSITION_NED: non-finite position or velocity')
    return LocalPosition(position, velocity)
