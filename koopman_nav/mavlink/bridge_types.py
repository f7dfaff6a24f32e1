"""The bridge's states, its view of the vehicle and its setpoints (mavlink.bridge)."""

from __future__ import annotations

from dataclasses import dataclass
import enum

from koopman_nav.mavlink import protocol as proto
from koopman_nav.mavlink.config import BridgeConfig
from koopman_nav.mavlink.protocol import Px4AutoSubMode, Px4MainMode
import numpy as np
from numpy.typing import NDArray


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
    EXITING = 'exiting'
    EXITED = 'exited'


FINAL_STATES = frozenset({BridgeState.LANDED, BridgeState.LINK_LOST, BridgeState.FAILED,
                          BridgeState.EXITED})
# States in which the vehicle must stay armed in OFFBOARD under our setpoints.
_OFFBOARD_FLIGHT = frozenset({BridgeState.TAKEOFF, BridgeState.TRACKING, BridgeState.HOVER})
_SILENT = frozenset({BridgeState.WAITING_FOR_HEARTBEAT, BridgeState.LANDED,
                     BridgeState.EXITED})  # no setpoints
_EXIT_MODES = {'hold': proto.HOLD_MODE, 'land': (Px4MainMode.AUTO, Px4AutoSubMode.LAND)}


@dataclass(frozen=True)
class UavState:
    """
    The vehicle's state in ROS conventions: ENU ``map`` and FLU ``base_link``.

    position_enu [m] (PX4's local position plus ``local_origin_m``), velocity_enu [m/s] (in
    the map frame), orientation_xyzw (FLU in ENU; the identity until an ATTITUDE arrives),
    received_s: the caller's clock at receipt [s].
    """

    position_enu: NDArray[np.float64]
    velocity_enu: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]
    received_s: float


@dataclass(frozen=True)
class Setpoint:
    """
    What the bridge streams, in ENU ``map``.

    A velocity [m/s] or a position [m], and the heading ``yaw_enu`` [rad] (REP-103), or
    None to leave yaw to PX4.
    """

    kind: str  # 'velocity' or 'position'
    vector_enu: NDArray[np.float64]
    yaw_enu: float | None


def open_connection(config: BridgeConfig):
    """Open the pymavlink connection of ``config`` (MAVLink 2, our system and component ids)."""
    from pymavlink import mavutil  # imported here: protocol set MAVLINK20 first

    return mavutil.mavlink_connection(config.connection, baud=config.baud_rate,
                                      source_system=config.system_id,
                                      source_component=config.component_id,
                                      dialect=proto.DIALECT, autoreconnect=True)
