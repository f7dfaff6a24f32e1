"""
A PX4-like multicopter under offboard velocity control, integrated at a fixed physics rate.

The model stands in for PX4 SITL. It is deliberately not the MPC's model, so the MPC has to
cope with the mismatch. At every physics step:

1. the velocity reference in force is the command received ``command_latency_s`` earlier
   (zero velocity before the first command; None means hold position, as PX4 does after an
   offboard loss: v_ref = K_pos (p_hold - p), with MPC_XY_P / MPC_Z_P);
2. it is clipped to the velocity limits (MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP, MPC_Z_VEL_MAX_DN);
3. the acceleration command is K_vel (v_ref - v), K_vel horizontal 1.8 and vertical 4.0 [1/s]
   (MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC), clipped to the vertical limits MPC_ACC_UP_MAX (4 m/s^2)
   and MPC_ACC_DOWN_MAX (3 m/s^2), then horizontally to MPC_ACC_HOR_MAX (5 m/s^2) and to the
   tilt limit MPC_TILTMAX_AIR (45 deg): |a_xy| <= (g + a_z) tan(tilt). PX4 applies the MPC_ACC_*
   limits in its setpoint generator, not in the velocity loop itself; applying them here is the
   approximation of this model. The loop has no integrator or derivative term;
4. the achieved acceleration follows the command through a first-order lag
   (``actuator_time_constant_s``, the attitude and thrust response); an explicit Euler step is
   a convex combination, so the achieved acceleration never leaves the limits;
5. wind adds ``wind_drag_per_s`` * wind velocity [m/s^2] (mean plus first-order Gauss-Markov
   gusts), so a steady wind leaves a steady tracking error, as a loop without integrator would;
6. velocity and position are integrated (semi-implicit Euler); the ground z = 0 stops descent.

The attitude reported is that of the thrust vector a + g z (yaw held at 0).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math

from koopman_nav.validation import finite, non_negative_number, positive
import numpy as np
from numpy.typing import ArrayLike, NDArray

MIN_PHYSICS_RATE_HZ = 100.0  # [Hz] the lower bound on the integration rate


@dataclass(frozen=True)
class UavSimConfig:
    """Parameters of the simulated UAV (the ``simulator.uav`` group of the parameter file)."""

    k_vel_xy_per_s: float = 1.8  # [1/s] MPC_XY_VEL_P_ACC
    k_vel_z_per_s: float = 4.0  # [1/s] MPC_Z_VEL_P_ACC
    max_velocity_xy_m_s: float = 12.0  # [m/s] MPC_XY_VEL_MAX
    max_velocity_up_m_s: float = 3.0  # [m/s] MPC_Z_VEL_MAX_UP
    max_velocity_down_m_s: float = 1.5  # [m/s] MPC_Z_VEL_MAX_DN
    max_acceleration_xy_m_s2: float = 5.0  # [m/s^2] MPC_ACC_HOR_MAX
    max_acceleration_up_m_s2: float = 4.0  # [m/s^2] MPC_ACC_UP_MAX
    max_acceleration_down_m_s2: float = 3.0  # [m/s^2] MPC_ACC_DOWN_MAX
    max_tilt_deg: float = 45.0  # [deg] MPC_TILTMAX_AIR
    hold_gain_xy_per_s: float = 0.95  # [1/s] MPC_XY_P, position hold after a stale command
    hold_gain_z_per_s: float = 1.0  # [1/s] MPC_Z_P
    command_latency_s: float = 0.05  # [s] delay from command to the velocity loop
    actuator_time_constant_s: float = 0.05  # [s] first-order lag of the acceleration; 0 = none
    physics_rate_hz: float = 200.0  # [Hz] integration rate, >= 100
    wind_drag_per_s: float = 0.25  # [1/s] wind acceleration per unit wind velocity
    gust_time_constant_s: float = 2.0  # [s] correlation time of the gusts
    gravity_m_s2: float = 9.8  # [m/s^2] the paper's gravity

    def __post_init__(self) -> None:
        """Validate: gains and limits positive, latency and lag non-negative."""
        non_negative = ('command_latency_s', 'actuator_time_constant_s', 'wind_drag_per_s')
        for name, value in vars(self).items():
            finite(value, f'uav.{name}')
            if name in non_negative:
                non_negative_number(value, f'uav.{name}')
            else:
                positive(value, f'uav.{name}')
        if self.physics_rate_hz < MIN_PHYSICS_RATE_HZ:
            raise ValueError(f'uav.physics_rate_hz: expected >= {MIN_PHYSICS_RATE_HZ}, '
                             f'got {self.physics_rate_hz}')
        if self.max_tilt_deg >= 90.0:
            raise ValueError(f'uav.max_tilt_deg: expected < 90, got {self.max_tilt_deg}')


def quaternion_from_z_axis(axis: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the shortest rotation (quaternion x, y, z, w) taking +z onto the unit ``axis``."""
    x, y, z = axis
    w = 1.0 + z
    if w < 1e-9:  # pointing straight down: a half turn about x
        return np.array([1.0, 0.0, 0.0, 0.0])
    quaternion = np.array([-y, x, 0.0, w])
    return quaternion / np.linalg.norm(quaternion)


class UavModel:
    """
    The UAV's state and its PX4-like velocity loop.

    Args:
    ----
    config: the model parameters.
    position: (3,) start position [m, ENU map].
    wind_mean_m_s: (3,) mean wind [m/s]; ``gust_std_m_s`` [m/s] the gusts' std per axis.
    rng: the generator of the gusts.

    """

    def __init__(self, config: UavSimConfig, position: ArrayLike,
                 wind_mean_m_s: ArrayLike = (0.0, 0.0, 0.0), gust_std_m_s: float = 0.0,
                 rng: np.random.Generator | None = None) -> None:
        self.config = config
        self.position = np.array(position, dtype=float)
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)  # achieved by the airframe, without wind [m/s^2]
        self.time_s = 0.0
        self._step_s = 1.0 / config.physics_rate_hz
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._wind_mean = np.asarray(wind_mean_m_s, dtype=float)
        self._gust_std_m_s = gust_std_m_s
        self._gust = np.zeros(3)
        self._pending: deque[tuple[float, NDArray[np.float64] | None]] = deque()
        self._reference: NDArray[np.float64] | None = np.zeros(3)
        self._hold_position: NDArray[np.float64] | None = None
        self._tan_tilt = math.tan(math.radians(config.max_tilt_deg))
        self._reported_orientation: NDArray[np.float64] | None = None

    def set_state(self, position: ArrayLike, velocity: ArrayLike,
                  orientation: ArrayLike | None = None) -> None:
        """
        Put the UAV where an external vehicle reports it (the model is not integrated then).

        Args:
        ----
        position: (3,) [m, ENU map].
        velocity: (3,) [m/s, ENU map].
        orientation: (4,) quaternion x, y, z, w, or None to derive the attitude from the
            model as usual.

        """
        values = [np.array(position, dtype=float), np.array(velocity, dtype=float)]
        for name, value in zip(('position', 'velocity'), values):
            if value.shape != (3,) or not np.all(np.isfinite(value)):
                raise ValueError(f'{name}: expected 3 finite numbers, got {value!r}')
        quaternion = None
        if orientation is not None:
            quaternion = np.array(orientation, dtype=float)
            norm = np.linalg.norm(quaternion) if quaternion.shape == (4,) else 0.0
            if not (math.isfinite(norm) and norm > 0.0):
                raise ValueError(f'orientation: expected a quaternion x y z w, got '
                                 f'{orientation!r}')
            quaternion = quaternion / norm
        self.position, self.velocity = values
        self._reported_orientation = quaternion

    def command(self, v_ref_enu: ArrayLike | None) -> None:
        """
        Send a velocity reference (3,) [m/s, ENU], or None to hold position.

        It reaches the velocity loop ``command_latency_s`` after the current time.
        """
        value = None if v_ref_enu is None else np.array(v_ref_enu, dtype=float)
        if value is not None and (value.shape != (3,) or not np.all(np.isfinite(value))):
            raise ValueError(f'v_ref_enu: expected 3 finite numbers, got {v_ref_enu!r}')
        self._pending.append((self.time_s + self.config.command_latency_s, value))

    @property
    def wind_m_s(self) -> NDArray[np.float64]:
        """Return the current wind velocity (3,) [m/s]: mean plus gust."""
        return self._wind_mean + self._gust

    def orientation_xyzw(self) -> NDArray[np.float64]:
        """
        Return the attitude quaternion (x, y, z, w) of the thrust vector, yaw 0.

        Or the attitude an external vehicle reported last, see :meth:`set_state`.
        """
        if self._reported_orientation is not None:
            return self._reported_orientation.copy()
        thrust = self.acceleration + np.array([0.0, 0.0, self.config.gravity_m_s2])
        norm = np.linalg.norm(thrust)
        if norm <= 0.0:
            return np.array([0.0, 0.0, 0.0, 1.0])
        return quaternion_from_z_axis(thrust / norm)

    def _velocity_reference(self) -> NDArray[np.float64]:
        cfg = self.config
        while self._pending and self._pending[0][0] <= self.time_s + 1e-12:
            self._reference = self._pending.popleft()[1]
            self._hold_position = None
        if self._reference is None:
            if self._hold_position is None:
                self._hold_position = self.position.copy()
            error = self._hold_position - self.position
            v_ref = np.array([cfg.hold_gain_xy_per_s * error[0],
                              cfg.hold_gain_xy_per_s * error[1],
                              cfg.hold_gain_z_per_s * error[2]])
        else:
            v_ref = self._reference.copy()
        speed_xy = math.hypot(v_ref[0], v_ref[1])
        if speed_xy > cfg.max_velocity_xy_m_s:
            v_ref[:2] *= cfg.max_velocity_xy_m_s / speed_xy
        v_ref[2] = min(max(v_ref[2], -cfg.max_velocity_down_m_s), cfg.max_velocity_up_m_s)
        return v_ref

    def acceleration_command(self, v_ref: NDArray[np.float64]) -> NDArray[np.float64]:
        """K_vel (v_ref - v) clipped to the vertical, horizontal and tilt limits (3,)."""
        cfg = self.config
        error = v_ref - self.velocity
        command = np.array([cfg.k_vel_xy_per_s * error[0], cfg.k_vel_xy_per_s * error[1],
                            cfg.k_vel_z_per_s * error[2]])
        command[2] = min(max(command[2], -cfg.max_acceleration_down_m_s2),
                         cfg.max_acceleration_up_m_s2)
        limit_xy = min(cfg.max_acceleration_xy_m_s2,
                       (cfg.gravity_m_s2 + command[2]) * self._tan_tilt)
        norm_xy = math.hypot(command[0], command[1])
        if norm_xy > limit_xy:
            command[:2] *= limit_xy / norm_xy
        return command

    def advance(self, dt_s: float) -> None:
        """Integrate ``dt_s`` [s] in physics steps of at most 1 / physics_rate_hz."""
        cfg = self.config
        steps = max(1, math.ceil(dt_s / self._step_s - 1e-9))
        h = dt_s / steps
        lag = 1.0 if cfg.actuator_time_constant_s <= 0 else min(
            1.0, h / cfg.actuator_time_constant_s)
        gust_decay = math.exp(-h / cfg.gust_time_constant_s)
        gust_kick = self._gust_std_m_s * math.sqrt(1.0 - gust_decay ** 2)
        for _ in range(steps):
            command = self.acceleration_command(self._velocity_reference())
            self.acceleration = self.acceleration + lag * (command - self.acceleration)
            if self._gust_std_m_s > 0:
                self._gust = (gust_decay * self._gust
                              + gust_kick * self._rng.standard_normal(3))
            total = self.acceleration + cfg.wind_drag_per_s * self.wind_m_s
            self.velocity = self.velocity + h * total
            self.position = self.position + h * self.velocity
            if self.position[2] < 0.0:
                self.position[2] = 0.0
                self.velocity[2] = max(self.velocity[2], 0.0)
            self.time_s += h
