"""
Parameters of the MAVLink bridge to PX4: one frozen, validated dataclass.

The defaults fly PX4 SITL: its offboard MAVLink link sends from UDP 14580 to 127.0.0.1:14540
(ROMFS/px4fmu_common/init.d-posix/px4-rc.mavlink), so the bridge listens on 14540 and answers
whoever talks to it. The stream, warm-up and watchdog defaults follow PX4's offboard rules: a
setpoint stream above 2 Hz for more than 1 s before OFFBOARD, and the offboard-loss failsafe
COM_OF_LOSS_T (1 s by default) when it stops.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

from koopman_nav.mavlink.protocol import mavlink
from koopman_nav.parameters import config_options
from koopman_nav.validation import axes, boolean, finite, integer, non_negative, one_of, positive

_MAX_MAVLINK_ID = 255  # system and component ids are uint8
CONNECTION_PREFIXES = ('udpin:', 'udpout:', 'udp:', 'tcp:', 'tcpin:', '/dev/', 'COM')
ON_EXIT_MODES = ('hold', 'land')
YAW_MODES = ('initial', 'fixed', 'velocity')
_PARAM_ID_LENGTH = 16  # PARAM_REQUEST_READ.param_id is char[16]


@dataclass(frozen=True)
class BridgeConfig:
    """
    Parameters of :class:`koopman_nav.mavlink.bridge.MavlinkBridge`; all have defaults.

    Attributes
    ----------
    connection: pymavlink connection string: 'udpin:HOST:PORT' listens (PX4 SITL's offboard
        link, the default), 'udpout:HOST:PORT' sends first, 'tcp:HOST:PORT' connects, and a
        serial device ('/dev/ttyACM0') uses ``baud_rate``.
    baud_rate: serial links only [baud] (PX4 TELEM2 for companions: 921600).
    system_id: our MAVLink system id [-] (255: the usual ground-station id).
    component_id: our MAVLink component id [-] (MAV_COMP_ID_MISSIONPLANNER).
    target_system: the vehicle's system id [-]; 0 takes the first autopilot heard.
    target_component: the vehicle's component id [-]; 0 takes the heartbeat's sender.
    heartbeat_period_s: period of our HEARTBEAT [s] (MAVLink: about 1 Hz); also the retry
        period of a connection that could not be opened.
    heartbeat_timeout_s: the link is lost when no vehicle HEARTBEAT came for this long [s]
        (MAVLink's heartbeat service: about 4-5 missed beats).
    setpoint_rate_hz: rate of the velocity setpoint stream [Hz]; PX4 needs more than 2 Hz and
        leaves OFFBOARD after COM_OF_LOSS_T without it.
    command_timeout_s: the watchdog: a /cmd_vel command older than this is replaced by a
        position hold where the hold began [s]; keep it below COM_OF_LOSS_T.
    hold_below_speed_m_s: a /cmd_vel slower than this is the planner's hold and is flown as
        a position hold too [m/s]: PX4 drifts under zero-velocity setpoints.
    offboard_warmup_s: how long setpoints are streamed before OFFBOARD is requested [s]; PX4
        refuses OFFBOARD before more than 1 s of stream.
    ack_timeout_s: how long a command waits for its COMMAND_ACK before it is sent again, and
        the pause after a rejection [s].
    command_retries: resends of a refused or unanswered command before the bridge fails [-].
    mode_confirm_timeout_s: how long after an accepting ACK the HEARTBEAT may take to show the
        new mode or armed state before the command is sent again [s] (heartbeats come at 1 Hz).
    arm_timeout_s: how long arming is retried, with a growing pause, while PX4 answers
        MAV_RESULT_TEMPORARILY_REJECTED (as it does in its first seconds after boot) [s].
    arm_retry_max_s: the longest pause between two arm requests [s]; the pause starts at
        ``ack_timeout_s`` and doubles.
    takeoff_altitude_m: take-off altitude in ``map`` [m] (z of the scenario's start): PX4's
        local origin anchors ``map``, not the wandering estimate at arming.
    takeoff_speed_m_s: climb rate of the take-off's position setpoint [m/s].
    takeoff_tolerance_m: the take-off ends this far below its altitude [m].
    max_velocity_m_s: per-axis bound (x, y, z in ENU) on every velocity setpoint sent [m/s].
    local_origin_m: where PX4's local NED origin (normally its position at boot) lies in the
        ROS ``map`` frame, (x, y, z) ENU [m]; map position = ENU(local position) + this.
    goal_tolerance_m: the goal is reached within this distance [m]; inside the scenarios' 0.3 m,
        so the simulator's mission ends at the goal before the bridge stops following the MPC.
    hover_before_land_s: hover this long at the goal before landing [s].
    land_at_goal: land (MAV_CMD_NAV_LAND) after the hover at the goal; else hover there.
    on_exit: what PX4 is left in when the bridge stops in flight: 'hold' (AUTO.LOITER) or
        'land' (AUTO.LAND), requested and confirmed in the HEARTBEAT before the bridge exits,
        so PX4 never falls into its offboard-loss failsafe.
    exit_timeout_s: how long the bridge waits at exit for PX4 to confirm that mode [s].
    yaw_mode: the heading every setpoint commands: 'initial' (the heading at arming), 'fixed'
        (``yaw_deg``) or 'velocity' (along the horizontal velocity command).
    yaw_deg: the 'fixed' heading in ``map`` [deg] (REP-103: 0 = east, counter-clockwise).
    yaw_min_speed_m_s: in 'velocity' mode, slower horizontal commands keep the last heading
        [m/s].
    vehicle_parameters: PX4 parameters read and logged once connected (their values decide
        what PX4 does when the stream stops).

    """

    connection: str = 'udpin:127.0.0.1:14540'
    baud_rate: int = 921600
    system_id: int = 255
    component_id: int = mavlink.MAV_COMP_ID_MISSIONPLANNER
    target_system: int = 0
    target_component: int = 0
    heartbeat_period_s: float = 1.0
    heartbeat_timeout_s: float = 5.0
    setpoint_rate_hz: float = 20.0
    command_timeout_s: float = 0.5
    hold_below_speed_m_s: float = 0.01
    offboard_warmup_s: float = 1.5
    ack_timeout_s: float = 1.0
    command_retries: int = 3
    mode_confirm_timeout_s: float = 3.0
    takeoff_altitude_m: float = 2.0
    takeoff_speed_m_s: float = 1.0
    takeoff_tolerance_m: float = 0.2
    max_velocity_m_s: tuple[float, ...] = (2.0, 2.0, 1.0)
    local_origin_m: tuple[float, ...] = (0.0, 0.0, 0.0)
    goal_tolerance_m: float = 0.25
    hover_before_land_s: float = 2.0
    land_at_goal: bool = False
    arm_timeout_s: float = 30.0
    arm_retry_max_s: float = 4.0
    on_exit: str = 'hold'
    exit_timeout_s: float = 4.0
    yaw_mode: str = 'initial'
    yaw_deg: float = 0.0
    yaw_min_speed_m_s: float = 0.3
    vehicle_parameters: tuple[str, ...] = ('COM_OF_LOSS_T', 'COM_OBL_RC_ACT', 'NAV_DLL_ACT',
                                           'COM_DISARM_PRFLT')

    def __post_init__(self) -> None:
        if not isinstance(self.connection, str) or not self.connection.startswith(
                CONNECTION_PREFIXES):
            raise ValueError(f'connection: expected a pymavlink connection string starting '
                             f'with one of {CONNECTION_PREFIXES}, got {self.connection!r}')
        for name, low, high in (('system_id', 1, _MAX_MAVLINK_ID),
                                ('component_id', 1, _MAX_MAVLINK_ID),
                                ('target_system', 0, _MAX_MAVLINK_ID),
                                ('target_component', 0, _MAX_MAVLINK_ID),
                                ('command_retries', 0, None), ('baud_rate', 1, None)):
            object.__setattr__(self, name, integer(getattr(self, name), name, low, high))
        for name in ('heartbeat_period_s', 'heartbeat_timeout_s', 'setpoint_rate_hz',
                     'command_timeout_s', 'ack_timeout_s', 'mode_confirm_timeout_s',
                     'takeoff_altitude_m', 'takeoff_speed_m_s', 'goal_tolerance_m',
                     'hold_below_speed_m_s',
                     'arm_timeout_s', 'arm_retry_max_s', 'exit_timeout_s'):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        for name in ('offboard_warmup_s', 'takeoff_tolerance_m', 'hover_before_land_s',
                     'yaw_min_speed_m_s'):
            object.__setattr__(self, name, non_negative(getattr(self, name), name))
        object.__setattr__(self, 'max_velocity_m_s',
                           axes(self.max_velocity_m_s, 'max_velocity_m_s', positive))
        object.__setattr__(self, 'local_origin_m', axes(self.local_origin_m, 'local_origin_m'))
        boolean(self.land_at_goal, 'land_at_goal')
        for name, choices in (('on_exit', ON_EXIT_MODES), ('yaw_mode', YAW_MODES)):
            one_of(getattr(self, name), name, choices)
        object.__setattr__(self, 'yaw_deg', finite(self.yaw_deg, 'yaw_deg'))
        try:
            names = tuple(self.vehicle_parameters)
        except TypeError:
            names = None
        if names is None or not all(isinstance(n, str) and 0 < len(n) <= _PARAM_ID_LENGTH
                                    for n in names):
            raise ValueError(f'vehicle_parameters: expected PX4 parameter names of 1 to '
                             f'{_PARAM_ID_LENGTH} characters, got {self.vehicle_parameters!r}')
        object.__setattr__(self, 'vehicle_parameters', names)

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'bridge'
                        ) -> 'BridgeConfig':
        """Build a config from flat ROS-style parameters, e.g. {'bridge.connection': ...}."""
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'bridge parameter'))

    @property
    def setpoint_period_s(self) -> float:
        """Period of the setpoint stream [s]."""
        return 1.0 / self.setpoint_rate_hz
