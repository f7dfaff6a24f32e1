"""The fake vehicle's parameters: what PX4 v1.14.3 SITL was measured to do."""

from __future__ import annotations

from dataclasses import dataclass

from koopman_nav.mavlink.protocol import mavlink

# PX4 parameters it answers (name: (value, MAV_PARAM_TYPE)), PX4 v1.14.3 defaults.
PARAMETERS = {
    'COM_OF_LOSS_T': (1.0, mavlink.MAV_PARAM_TYPE_REAL32),
    'COM_OBL_RC_ACT': (0, mavlink.MAV_PARAM_TYPE_INT32),
    'NAV_DLL_ACT': (0, mavlink.MAV_PARAM_TYPE_INT32),
    'COM_DISARM_PRFLT': (10.0, mavlink.MAV_PARAM_TYPE_REAL32),
    'COM_RC_IN_MODE': (1, mavlink.MAV_PARAM_TYPE_INT32),
}
# SYS_STATUS sensors reported present, enabled and healthy.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_GPS)


@dataclass(frozen=True)
class FakeVehicleConfig:
    """
    Parameters of :class:`FakeVehicle`, PX4 names in brackets.

    The defaults are what PX4 v1.14.3 SITL was measured to do (the measurements:
    docs/design/mavlink.md, "Fake vehicle defaults").

    local_port: UDP port it binds on 127.0.0.1 (0: any free port; SITL: 14580).
    remote_port: UDP port it sends to until someone talks to it (SITL: 14540).
    system_id, component_id: its MAVLink ids (PX4: 1, MAV_COMP_ID_AUTOPILOT1).
    heartbeat_rate_hz: HEARTBEAT, EXTENDED_SYS_STATE, SYS_STATUS, HOME_POSITION rate [Hz].
    telemetry_rate_hz: LOCAL_POSITION_NED and ATTITUDE rate [Hz].
    velocity_gain_per_s: [MPC_XY_VEL_P_ACC] gain of its velocity loop [1/s].
    max_acceleration_m_s2: [MPC_ACC_HOR] bound on the norm of that acceleration [m/s^2].
    velocity_tracking_ratio: the steady velocity reached for a velocity setpoint, as a share
        of it.
    position_gain_per_s: [MPC_XY_P] gain of the position loop of position setpoints and Hold.
    max_hold_speed_m_s: speed bound of that position loop [m/s].
    drift_speed_std_m_s: stationary std of the disturbance velocity that velocity control does
        not reject [m/s].
    drift_time_constant_s: its correlation time [s].
    estimate_error_std_m: stationary std of the position estimate's error per axis [m].
    estimate_time_constant_s: its correlation time [s].
    yaw_rate_rad_s: the turn rate toward a yaw setpoint [rad/s].
    min_setpoint_rate_hz: the proof-of-life rate of the setpoint stream [Hz] (PX4: 2).
    arm_min_stream_s: stream needed before arming in OFFBOARD is accepted [s].
    arming_ready_after_s: arming is TEMPORARILY_REJECTED this long after boot [s].
    offboard_loss_timeout_s: [COM_OF_LOSS_T] stream gap that leaves OFFBOARD [s] (PX4: 1).
    descent_speed_m_s: landing and failsafe descent speed [m/s].
    disarm_after_landing_s: disarm this long after touching down [s].
    preflight_disarm_s: [COM_DISARM_PRFLT] disarm when armed this long without take-off [s].
    arm_rejections: how many arm requests it refuses (MAV_RESULT_DENIED) before accepting.
    offboard_requires_stream: refuse OFFBOARD (TEMPORARILY_REJECTED) without a stream, as the
        PX4 documentation says; real v1.14.3 accepts it, so the default is False.
    yaw_ned_rad: its heading at boot in NED [rad].
    seed: seed of the drift and the estimate error.
    """

    local_port: int = 0
    remote_port: int = 14540
    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_rate_hz: float = 1.0
    telemetry_rate_hz: float = 30.0
    velocity_gain_per_s: float = 1.8
    max_acceleration_m_s2: float = 3.0
    velocity_tracking_ratio: float = 0.82
    position_gain_per_s: float = 0.95
    max_hold_speed_m_s: float = 2.0
    drift_speed_std_m_s: float = 0.15
    drift_time_constant_s: float = 20.0
    estimate_error_std_m: float = 0.4
    estimate_time_constant_s: float = 30.0
    yaw_rate_rad_s: float = 1.0
    min_setpoint_rate_hz: float = 2.0
    arm_min_stream_s: float = 1.0
    arming_ready_after_s: float = 7.0
    offboard_loss_timeout_s: float = 1.0
    descent_speed_m_s: float = 0.7
    disarm_after_landing_s: float = 2.0
    preflight_disarm_s: float = 10.0
    arm_rejections: int = 0
    offboard_requires_stream: bool = False
    yaw_ned_rad: float = 0.0
    seed: int = 0


IDEAL = {'velocity_tracking_ratio': 1.0, 'drift_speed_std_m_s': 0.0,
         'estimate_error_std_m': 0.0, 'arming_ready_after_s': 0.0}
"""Options that turn off the imperfections (loose tracking, drift, estimate error, the boot
delay): for tests of the protocol alone."""
