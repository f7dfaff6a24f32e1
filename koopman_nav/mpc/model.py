"""
The MPC's model: the UAV's discrete dynamics, the bounds, the cost and the QP data.

The UAV with its velocity loop is the double integrator of the paper (Sec. II), state
x = [p, v] in the ENU map frame [m, m/s], input u the velocity reference [m/s]::

    dp/dt = v,    dv/dt = K_m (u - v),

discretised exactly with a zero-order hold (the matrix exponential of the augmented system).
K_m is the vehicle's loop gain K_vel, or with an actuator lag the slow pole of the lagged loop
(``MpcConfig.model_gain_per_s``; its fast pole is delay in the plan's lead). The acceleration
rows bound the vehicle's own command K_vel (u - v), what its limits apply to.

The QP of both backends (paper eqs. MPC_1..MPC_4 plus what a vehicle needs) is::

    min   sum_mu w_mu ||p_mu - r||_Q^2 + sum_mu ||u_mu - u_{mu-1}||_R^2
              + sum_mu (rho s_mu + w_s s_mu^2) + sum_mu (rho f_mu + w_s f_mu^2)
    s.t.  x_0 = x(k),  x_{mu+1} = A x_mu + B u_mu,                       mu = 0..H-1
          -b_mu <= v_mu <= b_mu                                          mu = 1..H
          -a_mu <= K_vel (u_mu - v_mu) <= a_mu,  -v_max <= u_mu <= v_max   mu = 0..H-1
          eta_i,mu^T p_mu + s_mu >= d_i + eta_i,mu^T p_i,mu  (every obstacle i),
          s_mu >= 0                                                      mu = 0..H
          z_mu + f_mu >= z_min,  f_mu >= 0                               mu = 0..H

with w_mu = 1 and w_H the terminal weight, u_{-1} = v_0. b_mu = v_max and a_mu = a_max unless
the measured velocity already exceeds v_max (see :func:`velocity_envelope`), so the hard
constraints are always feasible, and with the slacks the whole QP is. There is one slack per
step, shared by the obstacles: s_mu is the largest violation of a half-space at step mu, the
penalty is the L1 norm over the steps of these largest violations, and a step with violations
is penalised as much as its worst one (two obstacles violated at the same step, which needs
both within their margins at once, cost only the larger violation); with one obstacle it is
the same problem as one slack per obstacle and step. Why: docs/design/mpc.md, "One slack per
step".

The altitude floor z_min (``min_altitude_m``; the rows are left out when ``altitude_floor`` is
false) is one more half-space, eta = (0, 0, 1) with offset z_min, with a slack f_mu of its own
rather than a share of s_mu: with a shared slack, a step that must violate an obstacle's
half-space by s_mu (a start inside the margin) could also sink s_mu below the floor at no
cost, and the floor is the one constraint whose violation is a crash whatever the predictions
say (its cost in solve time: docs/design/mpc.md, "The floor's own slack"). A start below the
floor (on the ground before take-off) makes f_0 > 0 and the first steps' f_mu > 0: the plan
climbs as fast as the bounds allow, every step below the floor costing rho per metre.

Exactness of the penalty: if the hard problem (all s = 0 and f = 0) is feasible and
lambda*_i,mu and phi*_mu are the multipliers of its obstacle and floor rows, then every
rho > max_mu max(sum_i |lambda*_i,mu|, |phi*_mu|) makes the hard optimum the optimum of the soft
problem (the exact-penalty theorem for convex programs, e.g. Nocedal and Wright, Thm. 17.3,
with the norm sum_mu (l_inf over the obstacles + |floor violation|), whose dual norm is l_inf
over the steps of the larger of l1 over the obstacles and the floor's |phi*_mu|): a slack s_mu
lowers every half-space of step mu by s_mu, which saves at most sum_i lambda*_i,mu s_mu of the
cost and costs rho s_mu, and f_mu lowers the floor, saving at most |phi*_mu| f_mu for rho f_mu.
The multipliers are the cost's sensitivity to moving one half-space by 1 m; the goal is clipped
to ``max_reference_distance_m`` from p_0, so they stay bounded, roughly by 2 max(Q) (H + w_H)
times that distance; the floor's are bounded the same way. The test suite checks exactness
against a CVXPY solve with hard obstacle constraints (and a hard floor). Why rho = 1e3 [1/m]:
docs/design/mpc.md, "Penalty weight".
"""

from __future__ import annotations

from dataclasses import dataclass

from koopman_nav.mpc.config import MpcConfig
import numpy as np
from numpy.typing import ArrayLike, NDArray
import scipy.linalg

STATE_DIM = 6
INPUT_DIM = 3
POSITION = slice(0, 3)
VELOCITY = slice(3, 6)


def discretize(velocity_gain_per_s: NDArray[np.float64], ts: float
               ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Zero-order-hold discretisation of the double integrator with velocity loop.

    Args:
    ----
    velocity_gain_per_s: (3,) diagonal of K_vel [1/s].
    ts: sampling period [s].

    Returns
    -------
    A: (6, 6) state matrix; B: (6, 3) input matrix of x(k+1) = A x(k) + B u(k).

    """
    gain = np.diag(np.asarray(velocity_gain_per_s, dtype=np.float64))
    continuous = np.zeros((STATE_DIM + INPUT_DIM, STATE_DIM + INPUT_DIM))
    continuous[POSITION, VELOCITY] = np.eye(3)
    continuous[VELOCITY, VELOCITY] = -gain
    continuous[VELOCITY, STATE_DIM:] = gain
    discrete = scipy.linalg.expm(continuous * ts)
    a_matrix = discrete[:STATE_DIM, :STATE_DIM].copy()
    b_matrix = discrete[:STATE_DIM, STATE_DIM:].copy()
    # K_vel is diagonal, so the axes are decoupled: exact zeros, not rounding, off the axes.
    coupled = np.kron(np.ones((2, 2)), np.eye(3)) > 0
    a_matrix[~coupled] = 0.0
    b_matrix[~np.vstack([np.eye(3), np.eye(3)]).astype(bool)] = 0.0
    return a_matrix, b_matrix


def rollout(a_matrix: NDArray[np.float64], b_matrix: NDArray[np.float64],
            state: NDArray[np.float64], inputs: NDArray[np.float64]) -> NDArray[np.float64]:
    """States x_0..x_H from x_0 = ``state`` under ``inputs`` (H, 3); returns (H + 1, 6)."""
    states = np.empty((inputs.shape[0] + 1, STATE_DIM))
    states[0] = state
    for step, command in enumerate(inputs):
        states[step + 1] = a_matrix @ states[step] + b_matrix @ command
    return states


def velocity_envelope(velocity_m_s: NDArray[np.float64], config: MpcConfig
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Velocity bounds b_mu and acceleration bounds a_mu that keep the hard constraints feasible.

    With |v_0| <= v_max (the normal case) these are v_max and a_max. When the measured velocity
    of an axis exceeds v_max (a gust, an overshoot), no plan meets |v_1| <= v_max, so the bound
    follows the fastest braking instead: w_0 = |v_0|, then while w_mu > v_max the reference
    u = clip(w_mu - a_max / K, -v_max, v_max), w_{mu+1} = c w_mu + (1 - c) u with
    c = exp(-K_m Ts) (K the vehicle's gain of the acceleration rows, K_m the model's, see
    ``MpcConfig.model_gain_per_s``). b_mu = max(v_max, w_mu);
    a_mu = max(a_max, K (w_mu - v_max)), which only exceeds a_max when even u = v_max needs more
    than a_max. That braking sequence satisfies every bound, so the QP is always feasible, and
    the command stays within v_max.

    Args:
    ----
    velocity_m_s: (3,) measured velocity v_0 [m/s].
    config: the planner's configuration (H, Ts, K_vel, v_max, a_max).

    Returns
    -------
    velocity_bounds: (H + 1, 3) b_mu [m/s] (row 0 is |v_0| or v_max, the measurement itself).
    acceleration_bounds: (H, 3) a_mu [m/s^2].

    """
    v_max = np.asarray(config.max_velocity_m_s)
    a_max = np.asarray(config.max_acceleration_m_s2)
    gain = np.asarray(config.velocity_gain_per_s)
    decay = np.exp(-np.asarray(config.model_gain_per_s) * config.ts)
    speed = np.abs(np.asarray(velocity_m_s, dtype=np.float64))
    velocity_bounds = np.empty((config.horizon_steps + 1, 3))
    acceleration_bounds = np.empty((config.horizon_steps, 3))
    if np.all(speed <= v_max):
        # The normal case, and what the loop below gives for it: the plain bounds.
        velocity_bounds[:] = v_max
        acceleration_bounds[:] = a_max
        return velocity_bounds, acceleration_bounds
    for step in range(config.horizon_steps):
        velocity_bounds[step] = np.maximum(v_max, speed)
        acceleration_bounds[step] = np.maximum(a_max, gain * (speed - v_max))
        braking = np.clip(speed - a_max / gain, -v_max, v_max)
        speed = np.where(speed > v_max, decay * speed + (1.0 - decay) * braking, speed)
    velocity_bounds[-1] = np.maximum(v_max, speed)
    return velocity_bounds, acceleration_bounds


def ramped_inputs(a_matrix: NDArray[np.float64], b_matrix: NDArray[np.float64],
                  state: NDArray[np.float64], targets: ArrayLike, config: MpcConfig
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return references that reach each velocity target (3,) or (K, 3) within the acceleration bound.

    u_mu = v_mu + clip(target - v_mu, -a_max / K, a_max / K), clipped to +-v_max (so each
    is a valid command even when the vehicle flies faster than v_max + a_max / K). Several
    targets are rolled out together (the evasive fallback scores dozens per call), each with
    the same numbers as alone: the products are summed in the matrix-vector order.

    Returns
    -------
    inputs: (H, 3) velocity references [m/s] and states: (H + 1, 6) the states they lead to,
    for one target; (K, H, 3) and (K, H + 1, 6) for K.

    """
    given = np.asarray(targets, dtype=float)
    targets = given.reshape(-1, INPUT_DIM)
    count = targets.shape[0]
    v_max = np.asarray(config.max_velocity_m_s, dtype=float)
    reach = np.asarray(config.max_acceleration_m_s2) / np.asarray(config.velocity_gain_per_s)
    inputs = np.empty((count, config.horizon_steps, INPUT_DIM))
    states = np.empty((count, config.horizon_steps + 1, STATE_DIM))
    states[:, 0] = state
    for step in range(config.horizon_steps):
        velocity = states[:, step, VELOCITY]
        inputs[:, step] = np.clip(velocity + np.clip(targets - velocity, -reach, reach),
                                  -v_max, v_max)
        states[:, step + 1] = (np.einsum('ij,kj->ki', a_matrix, states[:, step])
                               + np.einsum('ij,kj->ki', b_matrix, inputs[:, step]))
    if given.ndim == 1:
        return inputs[0], states[0]
    return inputs, states


def stage_weights(config: MpcConfig) -> NDArray[np.float64]:
    """(H + 1,) weights w_mu of the position error: 1, and ``terminal_weight`` at mu = H."""
    weights = np.ones(config.horizon_steps + 1)
    weights[-1] = config.terminal_weight
    return weights


@dataclass(frozen=True, eq=False)
class QpData:
    """
    One step's numbers of the QP, the same for both backends.

    Attributes
    ----------
    state: (6,) x_0 = [p, v] [m, m/s].
    reference: (3,) r, the (clipped) goal [m].
    normals: (M_max, H + 1, 3) eta_i,mu, unit; rows of unused obstacles are arbitrary.
    offsets_m: (M_max, H + 1) d_i + eta_i,mu^T p_i,mu [m], the right-hand sides.
    active: (M_max,) True for the obstacle slots in use.
    velocity_bounds_m_s: (H + 1, 3) b_mu.
    acceleration_bounds_m_s2: (H, 3) a_mu.
    floor_m: z_min, the altitude floor of the UAV centre [m], or None without a floor.

    """

    state: NDArray[np.float64]
    reference: NDArray[np.float64]
    normals: NDArray[np.float64]
    offsets_m: NDArray[np.float64]
    active: NDArray[np.bool_]
    velocity_bounds_m_s: NDArray[np.float64]
    acceleration_bounds_m_s2: NDArray[np.float64]
    floor_m: float | None = None


@dataclass(frozen=True, eq=False)
class QpSolution:
    """
    What a backend returns.

    Attributes
    ----------
    states: (H + 1, 6), inputs: (H, 3), slacks_m: (H + 1,) the primal solution (NaN when the
        solver returned none); slacks_m[mu] is s_mu, shared by the obstacles of step mu.
    solved: True if the solver reports an optimal solution.
    status: the solver's own status text.
    iterations: solver iterations.
    solver_time_s: the solver's own solve time [s] (setup and updates excluded).
    multipliers: (M_max, H + 1) multipliers of the obstacle rows, or None.
    floor_slacks_m: (H + 1,) f_mu, the floor's slacks [m] (NaN when the solver returned none),
        or None without a floor.
    floor_multipliers: (H + 1,) multipliers of the floor rows, or None.

    """

    states: NDArray[np.float64]
    inputs: NDArray[np.float64]
    slacks_m: NDArray[np.float64]
    solved: bool
    status: str
    iterations: int
    solver_time_s: float
    multipliers: NDArray[np.float64] | None = None
    floor_slacks_m: NDArray[np.float64] | None = None
    floor_multipliers: NDArray[np.float64] | None = None


def floor_violations(data: QpData, states: NDArray[np.float64]) -> NDArray[np.float64]:
    """
    Return the smallest floor slacks ``states`` allow, (H + 1,) [m].

    They are max(0, z_min - z_mu), zeros without a floor.
    """
    if data.floor_m is None:
        return np.zeros(states.shape[0])
    return np.maximum(0.0, data.floor_m - states[:, 2])


def qp_cost(config: MpcConfig, data: QpData, states: NDArray[np.float64],
            inputs: NDArray[np.float64], slacks_m: NDArray[np.float64],
            floor_slacks_m: NDArray[np.float64] | None = None) -> float:
    """
    Return the QP's objective at a point (both backends' solutions are compared with it).

    Args:
    ----
    config: the planner's configuration (weights).
    data: the step's QP data (reference, v_0, active slots, floor).
    states: (H + 1, 6) states.
    inputs: (H, 3) inputs.
    slacks_m: (H + 1,) the per-step slacks s_mu [m] (they only enter the cost when an
        obstacle is present).
    floor_slacks_m: (H + 1,) the floor's slacks f_mu [m]; None takes the smallest that
        ``states`` allow, :func:`floor_violations` (they only enter the cost with a floor).

    """
    error = states[:, POSITION] - data.reference
    tracking = float(np.sum(stage_weights(config)[:, None] * np.asarray(config.position_weight)
                            * error ** 2))
    previous = np.vstack([data.state[VELOCITY], inputs[:-1]])
    rate = float(np.sum(np.asarray(config.input_rate_weight) * (inputs - previous) ** 2))
    penalty = 0.0
    if data.active.any():
        penalty = (config.slack_weight * float(np.sum(slacks_m))
                   + config.slack_quadratic_weight * float(np.sum(slacks_m ** 2)))
    if data.floor_m is not None:
        if floor_slacks_m is None:
            floor_slacks_m = floor_violations(data, states)
        penalty += (config.slack_weight * float(np.sum(floor_slacks_m))
                    + config.slack_quadratic_weight * float(np.sum(floor_slacks_m ** 2)))
    return tracking + rate + penalty
