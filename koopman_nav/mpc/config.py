"""
Parameters of the convex MPC planner: one frozen, validated dataclass.

The defaults are those of a PX4 multicopter flying among moving obstacles at walking-to-jogging
speed: the velocity loop of PX4 (MPC_XY_VEL_P_ACC = 1.8 1/s), PX4-like acceleration limits
(MPC_ACC_HOR = 3 m/s^2), the paper's Ts = 0.2 s and a 3 s horizon. The measured choices:
docs/design/mpc.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
import math

from koopman_nav.parameters import config_options
from koopman_nav.validation import axes, boolean, finite, integer, non_negative, one_of, positive

BACKENDS = ('daqp', 'osqp', 'cvxpy')
POLYTOPES = ('dodecahedron', 'tangent')
CVXPY_SOLVERS = ('CLARABEL', 'OSQP', 'SCS')

# Largest horizon and obstacle count accepted: far beyond any real-time use, they only catch
# typing errors (a horizon in seconds given as steps, say) before a huge QP is allocated.
_MAX_HORIZON_STEPS = 500
_MAX_OBSTACLES = 1000


@dataclass(frozen=True)
class MpcConfig:
    """
    Parameters of :class:`koopman_nav.mpc.MpcPlanner`; every field has a default.

    Per-axis fields are (x, y, z) tuples in the ENU map frame.

    Attributes
    ----------
    horizon_steps: H, the number of steps of the prediction horizon [steps] (15: 3 s at Ts).
    ts: sampling period Ts of the planner and of the obstacle predictions [s] (the paper: 0.2).
    backend: 'daqp' (dual active set on the condensed dense QP, the default: the fastest,
        see docs/mpc.md), 'osqp' (ADMM on the sparse QP set up once) or 'cvxpy' (the same
        problem as a DPP CVXPY problem, the oracle and the paper's baseline). All three solve
        the same exact-penalty problem.
    max_obstacles: M_max, the most obstacles one QP holds; nearer ones are kept when more are
        given [-]. Every allocated slot costs OSQP time per iteration even when switched off,
        and ten obstacles are more than a 3 s horizon meets (docs/design/mpc.md, "Obstacle
        slots").
    velocity_gain_per_s: K_vel, the gain of the vehicle's velocity loop per axis [1/s]
        (PX4 MPC_XY_VEL_P_ACC = 1.8, the paper's value, and MPC_Z_VEL_P_ACC = 4.0, the
        simulator's UAV). With ``actuator_time_constant_s`` the model's gain is the loop's
        dominant pole, see :attr:`model_gain_per_s`.
    max_velocity_m_s: v_max per axis [m/s]; bounds the planned velocities and every velocity
        reference sent, the command included.
    max_acceleration_m_s2: a_max per axis [m/s^2]; bounds K_vel (u_mu - v_mu), the acceleration
        the vehicle's velocity loop commands at the start of each step, what its limits apply
        to (PX4 MPC_ACC_HOR = 3; vertically 3, the smaller of the simulator's 4 up and 3
        down, so the vehicle does not saturate on a plan).
    position_weight: diagonal of Q, the weight of the position error per axis [1/m^2].
    terminal_weight: weight of the last stage mu = H relative to the others [-]; 1 is the
        paper's cost. A larger value pulls the end of the plan to the goal and cuts the
        overshoot at arrival.
    input_rate_weight: diagonal of R, the weight of the change of velocity reference
        ||u_mu - u_{mu-1}||_R^2 per axis [s^2/m^2], with u_{-1} the current velocity; 0 is the
        paper's cost. A small value smooths the command without slowing the approach.
    uav_radius_m: R, the radius of a sphere enclosing the UAV [m].
    safety_margin_m: delta_i, the extra margin kept from every obstacle unless its prediction
        gives its own [m]; d_i = R + R_i + delta_i.
    altitude_floor: keep the planned UAV centre above ``min_altitude_m`` (a soft constraint
        with the obstacles' exact penalty, see :mod:`koopman_nav.mpc.model`); false plans
        without a floor (a map frame whose ground is not at a known height, a landing).
    min_altitude_m: z_min, the lowest allowed z of the UAV centre in the map frame [m];
        0.5 = the UAV radius 0.3 plus 0.2 for what the flown path can dip below the plan
        (tracking error of the velocity loop, a gust, the path between two steps), with the
        ground at z = 0 (the simulator's, and PX4's home altitude in an ENU frame at take-off).
        Any height is accepted (a frame whose ground lies below z = 0); a start below it
        (on the ground before take-off) is a plan that climbs (docs/design/mpc.md, "Altitude
        floor").
    polytope: 'dodecahedron' (the paper: the face of a regular dodecahedron, fixed in the map
        frame, with the largest signed distance from p_0) or 'tangent' (the plane normal to
        p_0 - p_i,mu, the plane the dodecahedron approximates).
    slack_weight: weight of the L1 penalty on obstacle-constraint violations [1/m] (summed over
        the steps of each step's largest violation) and on floor violations (summed over the
        steps); exact (the hard solution is returned whenever one exists) as long as it
        exceeds, at every step, both the sum of the multipliers of the hard obstacle
        constraints and the multiplier of the hard floor, see :mod:`koopman_nav.mpc.model`.
    slack_quadratic_weight: weight of an added quadratic penalty on the slacks [1/m^2]. Its
        gradient is zero at a zero slack, so the L1 penalty stays exact; it makes the slack
        directions of the QP strictly convex, which OSQP converges on in about half the
        iterations (docs/design/mpc.md, "Quadratic slack penalty").
    slack_unit_m: the unit in which the OSQP backend solves for the slacks [m]; it brings the
        penalty's linear cost slack_weight * slack_unit_m (100) to the scale of the tracking
        gradient (2 w_H max(Q) max_reference_distance_m = 100), which keeps OSQP's cost
        scaling and relative tolerances meaningful for the tracking part (see
        :mod:`koopman_nav.mpc.osqp_backend`). It does not change the problem
        (docs/design/mpc.md, "Slack unit").
    max_reference_distance_m: the goal is moved towards p_0 to at most this distance [m]; it
        keeps the cost, hence the multipliers the exact penalty must exceed, bounded. Keep it
        above the horizon's reach v_max H Ts (6 m with the defaults), so that a far goal still
        gives the same dash at full speed.
    osqp_rho: OSQP's initial ADMM step size rho [-]; 1.0 instead of OSQP's 0.1 suits the many
        active obstacle rows (it adapts from there).
    eps_abs: OSQP absolute tolerance [-] (why 3e-4: docs/design/mpc.md, "OSQP tolerances").
    eps_rel: OSQP relative tolerance [-].
    max_primal_residual_m: largest OSQP primal residual ||A z - proj(A z)||_inf accepted from
        the first solve [m]; it bounds every constraint violation of the plan. Above it (the
        polishing missed the active set and eps_rel times the row values of a few metres
        leaves millimetres) OSQP continues from its iterate at ``refine_eps``.
    refine_eps: OSQP absolute and relative tolerance of that continuation [-].
    max_iter: OSQP iteration budget [-]; a plan that needs more falls back. It, not the wall
        clock, ends OSQP's solves.
    time_limit_s: OSQP's wall-clock budget [s] (OSQP time_limit), a watchdog only, far above
        the solve times so that a loaded machine gets the same plans as an idle one
        (docs/design/mpc.md, "Solver budget"). DAQP has no wall-clock budget at all.
    polishing: OSQP solution polishing (an active-set refinement to high accuracy).
    warm_start: start OSQP from the previous solution shifted by one step.
    cvxpy_solver: solver of the CVXPY backend: 'CLARABEL' (interior point, the default),
        'OSQP' or 'SCS'.
    command_latency_s: the delay from a command's publication to the vehicle's velocity loop
        [s] (the simulator's ``uav.command_latency_s``), at most ts. The planner plans from the
        measured state propagated over it with the previous command (the one in force until
        the new one arrives), and the obstacles' predictions interpolated to the same times,
        so the plan, its braking included, starts where the vehicle will be when the command
        takes effect; 0 plans from the measured state. The lead adds the actuator lag's
        equivalent delay, see :attr:`lead_s`.
    actuator_time_constant_s: tau, the first-order lag of the vehicle's acceleration behind
        its velocity loop's command [s] (the simulator's ``uav.actuator_time_constant_s``,
        the attitude and thrust response); 0 = none. The loop K / (tau s^2 + s + K) is
        modelled by its slow pole (:attr:`model_gain_per_s`) and its fast pole as a delay
        (:attr:`lead_s`); 4 K_vel tau < 1 (real poles) is required (docs/design/mpc.md,
        "Vehicle model").
    daqp_max_iter: DAQP iteration budget (active-set changes) [-]; a plan that needs more
        falls back.
    daqp_primal_tol: DAQP primal feasibility tolerance [m, m/s^2]: the largest violation of a
        constraint row it accepts.

    """

    horizon_steps: int = 15
    ts: float = 0.2
    backend: str = 'daqp'
    max_obstacles: int = 10
    velocity_gain_per_s: tuple[float, ...] = (1.8, 1.8, 4.0)
    max_velocity_m_s: tuple[float, ...] = (2.0, 2.0, 1.0)
    max_acceleration_m_s2: tuple[float, ...] = (3.0, 3.0, 3.0)
    position_weight: tuple[float, ...] = (1.0, 1.0, 1.0)
    terminal_weight: float = 5.0
    input_rate_weight: tuple[float, ...] = (0.5, 0.5, 0.5)
    uav_radius_m: float = 0.3
    safety_margin_m: float = 0.3
    altitude_floor: bool = True
    min_altitude_m: float = 0.5
    polytope: str = 'dodecahedron'
    slack_weight: float = 1.0e3
    slack_quadratic_weight: float = 5.0
    slack_unit_m: float = 0.1
    max_reference_distance_m: float = 10.0
    osqp_rho: float = 1.0
    eps_abs: float = 3.0e-4
    eps_rel: float = 3.0e-4
    max_primal_residual_m: float = 8.0e-4
    refine_eps: float = 1.0e-4
    max_iter: int = 4000
    time_limit_s: float = 1.0
    polishing: bool = True
    warm_start: bool = True
    cvxpy_solver: str = 'CLARABEL'
    command_latency_s: float = 0.05
    actuator_time_constant_s: float = 0.05
    daqp_max_iter: int = 1000
    daqp_primal_tol: float = 1.0e-6

    def __post_init__(self) -> None:
        for name, low, high in (('horizon_steps', 1, _MAX_HORIZON_STEPS),
                                ('max_obstacles', 0, _MAX_OBSTACLES),
                                ('max_iter', 1, None), ('daqp_max_iter', 1, None)):
            object.__setattr__(self, name, integer(getattr(self, name), name, low, high))
        for name in ('ts', 'uav_radius_m', 'slack_weight', 'max_reference_distance_m',
                     'eps_abs', 'eps_rel', 'time_limit_s', 'osqp_rho', 'slack_unit_m',
                     'max_primal_residual_m', 'refine_eps', 'daqp_primal_tol'):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        for name in ('safety_margin_m', 'terminal_weight', 'slack_quadratic_weight',
                     'command_latency_s', 'actuator_time_constant_s'):
            object.__setattr__(self, name, non_negative(getattr(self, name), name))
        for name in ('velocity_gain_per_s', 'max_velocity_m_s', 'max_acceleration_m_s2',
                     'position_weight'):
            object.__setattr__(self, name, axes(getattr(self, name), name, positive))
        object.__setattr__(self, 'input_rate_weight',
                           axes(self.input_rate_weight, 'input_rate_weight', non_negative))
        for name, allowed in (('backend', BACKENDS), ('polytope', POLYTOPES),
                              ('cvxpy_solver', CVXPY_SOLVERS)):
            one_of(getattr(self, name), name, allowed)
        object.__setattr__(self, 'min_altitude_m',
                           finite(self.min_altitude_m, 'min_altitude_m'))
        if self.command_latency_s > self.ts:
            raise ValueError(f'command_latency_s: expected at most ts = {self.ts} s (only the '
                             f'previous command is in force over the latency), got '
                             f'{self.command_latency_s} s')
        for name in ('polishing', 'warm_start', 'altitude_floor'):
            boolean(getattr(self, name), name)
        tau = self.actuator_time_constant_s
        worst = max(self.velocity_gain_per_s)
        if 4.0 * worst * tau >= 1.0:
            raise ValueError(f'actuator_time_constant_s: expected below 1 / (4 K_vel) = '
                             f'{1.0 / (4.0 * worst):.4g} s with velocity_gain_per_s up to '
                             f'{worst} 1/s (an overdamped loop), got {tau} s')

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'mpc'
                        ) -> 'MpcConfig':
        """
        Build a config from flat ROS-style parameters, e.g. {'mpc.horizon_steps': 15, ...}.

        Lists (as YAML and ROS give them) become tuples; unknown names are a ValueError.
        """
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'MPC parameter'))

    @property
    def model_gain_per_s(self) -> tuple[float, ...]:
        """
        Return K_m, the model's velocity gain per axis [1/s].

        The slow pole (1 - sqrt(1 - 4 K tau)) / (2 tau) of the lagged loop
        K / (tau s^2 + s + K); K itself without a lag.
        """
        tau = self.actuator_time_constant_s
        if tau == 0.0:
            return self.velocity_gain_per_s
        return tuple(2.0 * k / (1.0 + math.sqrt(1.0 - 4.0 * k * tau))
                     for k in self.velocity_gain_per_s)

    @property
    def lag_delay_s(self) -> tuple[float, ...]:
        """
        Return the lag's equivalent delay per axis [s]: 1 / the fast pole of the lagged loop.

        2 tau / (1 + sqrt(1 - 4 K tau)); with :attr:`model_gain_per_s` it keeps the loop's
        mean delay 1 / K (0 without a lag).
        """
        tau = self.actuator_time_constant_s
        return tuple(2.0 * tau / (1.0 + math.sqrt(1.0 - 4.0 * k * tau))
                     for k in self.velocity_gain_per_s)

    @property
    def lead_s(self) -> float:
        """
        Return how far ahead of the measurement a plan starts [s].

        ``command_latency_s`` plus the horizontal axes' mean lag delay (the plan has one time
        axis; the vertical delay differs by 14 ms with the defaults). The previous command is
        taken as in force over all of it: beyond ts (a ts under 0.106 s with the defaults) the
        command of the step before was in force for the first lead_s - ts.
        """
        return self.command_latency_s + 0.5 * (self.lag_delay_s[0] + self.lag_delay_s[1])

    @property
    def horizon_s(self) -> float:
        """Length H Ts of the horizon [s]."""
        return self.horizon_steps * self.ts
