"""
The MPC QP in condensed (dense) form: the inputs and slacks are the only variables.

The states are eliminated through the exact dynamics, x_mu = Phi_mu x_0 + Gamma_mu U with
U = [u_0 .. u_{H-1}], so the QP of :mod:`koopman_nav.mpc.model` becomes, with the decision
vector z = [U (3 H), s_1 .. s_H (the per-step obstacle slacks), f_1 .. f_H (the floor's)]::

    min  0.5 z^T P z + c^T z
    s.t. -v_max <= u <= v_max,  s >= 0,  f >= 0                      (simple bounds)
         -a_mu <= K_vel (u_mu - v_mu(U)) <= a_mu                      mu = 0..H-1
         -b_mu <= v_mu(U) <= b_mu   (only axes with |v_0| > v_max)     mu = 1..H
         eta_i,mu^T p_mu(U) + s_mu >= d_i + eta_i,mu^T p_i,mu        active i, mu = 1..H
         z_mu(U) + f_mu >= z_min   (when the floor is within reach)   mu = 1..H

It is the same problem the OSQP backend solves (the same mu = 0 treatment: s_0 and f_0 are
constants of the start; the same switching off of velocity rows that duplicate the input
bounds and of floor rows out of reach, see :mod:`koopman_nav.mpc.osqp_backend`), in the frame
centred at p_0, with the slacks in metres. P depends only on which slack blocks are present,
so it is built once per layout; the per-step work is the right-hand sides and the obstacle
rows, eta^T Gamma_p,mu, one small product per obstacle and step. Only the rows and slack blocks
in use are kept (dense solvers pay for every row), so the dimensions change from step to step.
"""

from __future__ import annotations

from dataclasses import dataclass

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import discretize, INPUT_DIM, QpData, stage_weights, STATE_DIM
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True, eq=False)
class CondensedQp:
    """
    One step's condensed QP (see the module docstring).

    Attributes
    ----------
    p_matrix: (n, n) P; c: (n,) c.
    lower, upper: (n,) bounds of z.
    g_matrix: (m, n) the general rows; g_lower, g_upper: (m,) their bounds (+-inf where off).
    has_slacks, has_floor: whether z holds the obstacle slacks s (an obstacle is active) and
        the floor slacks f (the floor is within reach).
    obstacle_rows: slice of the obstacle rows in g_matrix, in (slot, step) order.
    slots: the active obstacle slots, in the order of the obstacle rows.

    """

    p_matrix: NDArray[np.float64]
    c: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    g_matrix: NDArray[np.float64]
    g_lower: NDArray[np.float64]
    g_upper: NDArray[np.float64]
    has_slacks: bool
    has_floor: bool
    obstacle_rows: slice
    slots: NDArray[np.int64]


class Condenser:
    """
    Builds the condensed QP of each step for H, M_max and the configuration's weights.

    Args:
    ----
    config: the planner's configuration.

    """

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        horizon = config.horizon_steps
        self.horizon = horizon
        self.n_inputs = INPUT_DIM * horizon
        a_matrix, b_matrix = discretize(np.asarray(config.model_gain_per_s), config.ts)
        # Phi (H + 1, 6, 6) and Gamma (H + 1, 6, 3 H): x_mu = Phi_mu x_0 + Gamma_mu U.
        phi = np.empty((horizon + 1, STATE_DIM, STATE_DIM))
        gamma = np.zeros((horizon + 1, STATE_DIM, self.n_inputs))
        phi[0] = np.eye(STATE_DIM)
        for step in range(horizon):
            phi[step + 1] = a_matrix @ phi[step]
            gamma[step + 1] = a_matrix @ gamma[step]
            gamma[step + 1][:, INPUT_DIM * step:INPUT_DIM * (step + 1)] = b_matrix
        self.phi, self.gamma = phi, gamma
        self._gamma_p = np.ascontiguousarray(gamma[1:, :3])  # (H, 3, 3H), mu = 1..H
        self._phi_pv = phi[1:, :3, 3:]  # (H, 3, 3) how v_0 moves p_mu
        self._phi_vv = phi[:, 3:, 3:]  # (H + 1, 3, 3) how v_0 moves v_mu
        gain = np.asarray(config.velocity_gain_per_s)
        self._gain = gain
        self._v_max = np.asarray(config.max_velocity_m_s)
        # K (u_mu - v_mu(U)) for mu = 0..H-1: constant rows (3 H, 3 H).
        selector = np.eye(self.n_inputs).reshape(horizon, INPUT_DIM, self.n_inputs)
        self._acceleration_rows = (gain[None, :, None] * (selector - gamma[:-1, 3:])).reshape(
            self.n_inputs, self.n_inputs)
        self._velocity_rows = gamma[1:, 3:].reshape(self.n_inputs, self.n_inputs)
        # Cost of U: tracking and input rate (P_uu constant, c_u affine in v_0 and r - p_0).
        weights = stage_weights(config)[1:, None] * np.asarray(config.position_weight)
        weighted = weights[:, :, None] * self._gamma_p
        p_uu = 2.0 * np.einsum('mij,mik->jk', self._gamma_p, weighted)
        difference = np.eye(self.n_inputs) - np.eye(self.n_inputs, k=-INPUT_DIM)
        rate = np.tile(np.asarray(config.input_rate_weight), horizon)
        p_uu += 2.0 * difference.T @ (rate[:, None] * difference)
        self._p_uu = 0.5 * (p_uu + p_uu.T)
        self._tracking_gain = 2.0 * weighted  # c_u = sum_mu gamma_p^T (2 W (p_free - r))
        self._rate_gain = 2.0 * np.asarray(config.input_rate_weight)
        self._slack_hessian = 2.0 * config.slack_quadratic_weight
        self._p_cache: dict[tuple[bool, bool], NDArray[np.float64]] = {}

    def _p_matrix(self, has_slacks: bool, has_floor: bool) -> NDArray[np.float64]:
        key = (has_slacks, has_floor)
        if key not in self._p_cache:
            n = self.n_inputs + self.horizon * (has_slacks + has_floor)
            matrix = np.zeros((n, n))
            matrix[:self.n_inputs, :self.n_inputs] = self._p_uu
            index = np.arange(self.n_inputs, n)
            matrix[index, index] = self._slack_hessian
            self._p_cache[key] = matrix
        return self._p_cache[key]

    def floor_active(self, data: QpData) -> bool:
        """
        Tell whether the floor rows can bind (the OSQP backend's rule).

        They can when a floor is within the horizon's reach of z_0.
        """
        if not self.config.altitude_floor or data.floor_m is None:
            return False
        reach = self.config.ts * float(data.velocity_bounds_m_s[:-1, 2].sum())
        return bool(data.state[2] - reach <= data.floor_m)

    def build(self, data: QpData) -> CondensedQp:
        """Build the condensed QP of one step's data, in the frame centred at p_0."""
        config, horizon, n_u = self.config, self.horizon, self.n_inputs
        origin, velocity = data.state[:3], data.state[3:]
        has_slacks, has_floor = bool(data.active.any()), self.floor_active(data)
        n = n_u + horizon * (has_slacks + has_floor)
        slack_start, floor_start = n_u, n_u + horizon * has_slacks
        p_free = np.einsum('mij,j->mi', self._phi_pv, velocity)  # (H, 3) relative to p_0
        v_free = np.einsum('mij,j->mi', self._phi_vv, velocity)  # (H + 1, 3)
        c = np.zeros(n)
        c[:n_u] = self._tracking_c(p_free, data.reference - origin)
        c[:INPUT_DIM] -= self._rate_gain * velocity
        c[slack_start:floor_start] = config.slack_weight
        c[floor_start:] = config.slack_weight
        lower, upper = np.zeros(n), np.full(n, np.inf)
        lower[:n_u] = -np.tile(self._v_max, horizon)
        upper[:n_u] = np.tile(self._v_max, horizon)
        blocks, lows, highs = [self._acceleration_rows], [], []
        shift = (self._gain * v_free[:-1]).ravel()
        acceleration = data.acceleration_bounds_m_s2.ravel()
        lows.append(-acceleration + shift)
        highs.append(acceleration + shift)
        # Velocity rows only where |v_0| > v_max (elsewhere they duplicate the input bounds).
        fast = np.abs(velocity) > self._v_max
        if fast.any():
            bounds = data.velocity_bounds_m_s[1:]
            fast_rows = np.tile(fast, horizon)
            blocks.append(self._velocity_rows[fast_rows])
            lows.append((-bounds - v_free[1:]).ravel()[fast_rows])
            highs.append((bounds - v_free[1:]).ravel()[fast_rows])
        general = [np.hstack([block, np.zeros((block.shape[0], n - n_u))]) for block in blocks]
        start = sum(block.shape[0] for block in general)
        slots = np.flatnonzero(data.active)
        if has_slacks:
            normals = data.normals[slots, 1:]  # (k, H, 3)
            rows = np.zeros((slots.size, horizon, n))
            rows[:, :, :n_u] = np.einsum('kmi,mij->kmj', normals, self._gamma_p)
            rows[:, np.arange(horizon), slack_start + np.arange(horizon)] = 1.0
            offsets = (data.offsets_m[slots, 1:] - normals @ origin
                       - np.einsum('kmi,mi->km', normals, p_free))
            general.append(rows.reshape(-1, n))
            lows.append(offsets.ravel())
            highs.append(np.full(offsets.size, np.inf))
        obstacle_rows = slice(start, start + slots.size * horizon * has_slacks)
        if has_floor:
            rows = np.zeros((horizon, n))
            rows[:, :n_u] = self._gamma_p[:, 2]
            rows[np.arange(horizon), floor_start + np.arange(horizon)] = 1.0
            general.append(rows)
            lows.append(data.floor_m - origin[2] - p_free[:, 2])
            highs.append(np.full(horizon, np.inf))
        return CondensedQp(
            p_matrix=self._p_matrix(has_slacks, has_floor), c=c, lower=lower, upper=upper,
            g_matrix=np.vstack(general), g_lower=np.concatenate(lows),
            g_upper=np.concatenate(highs), has_slacks=has_slacks, has_floor=has_floor,
            obstacle_rows=obstacle_rows, slots=slots)

    def _tracking_c(self, p_free: NDArray[np.float64], reference: NDArray[np.float64]
                    ) -> NDArray[np.float64]:
        """c_u of the tracking cost: sum_mu Gamma_p,mu^T 2 w_mu Q (p_free,mu - r)."""
        return np.einsum('mij,mi->j', self._tracking_gain, p_free - reference)

    def unpack(self, qp: CondensedQp, z: NDArray[np.float64], data: QpData
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                          NDArray[np.float64] | None]:
        """
        Unpack a solution z into states, inputs, slacks and floor slacks, in the map frame.

        States (H + 1, 6) (by the exact dynamics), inputs (H, 3), slacks s (H + 1,) and floor
        slacks (H + 1,) or None.
        """
        horizon, n_u = self.horizon, self.n_inputs
        origin = data.state[:3]
        relative = np.concatenate([np.zeros(3), data.state[3:]])
        inputs = z[:n_u]
        states = self.phi @ relative + self.gamma @ inputs
        states[:, :3] += origin
        states[0] = data.state
        slacks = np.zeros(horizon + 1)
        if self.config.max_obstacles:
            start_violation = (data.offsets_m[data.active, 0]
                               - data.normals[data.active, 0] @ origin)
            slacks[0] = max(0.0, float(start_violation.max(initial=0.0)))
            if qp.has_slacks:
                slacks[1:] = z[n_u:n_u + horizon]
        floor_slacks = None
        if self.config.altitude_floor and data.floor_m is not None:
            floor_slacks = np.zeros(horizon + 1)
            floor_slacks[0] = max(0.0, data.floor_m - origin[2])
            if qp.has_floor:
                floor_slacks[1:] = z[n_u + horizon * qp.has_slacks:]
        return states, inputs.reshape(horizon, INPUT_DIM).copy(), slacks, floor_slacks

    def guess(self, previous: NDArray[np.float64] | None, previous_qp: CondensedQp | None,
              qp: CondensedQp) -> NDArray[np.float64] | None:
        """
        Return the previous solution moved one step on, laid out for ``qp``.

        The last input and slacks are repeated; None without a previous solution.
        """
        if previous is None or previous_qp is None:
            return None
        horizon, n_u = self.horizon, self.n_inputs
        guess = np.zeros(qp.c.size)
        inputs = previous[:n_u].reshape(horizon, INPUT_DIM)
        guess[:n_u] = np.vstack([inputs[1:], inputs[-1:]]).ravel()
        blocks = [(previous_qp.has_slacks, qp.has_slacks), (previous_qp.has_floor, qp.has_floor)]
        old, new = n_u, n_u
        for had, has in blocks:
            if had and has:
                block = previous[old:old + horizon]
                guess[new:new + horizon] = np.concatenate([block[1:], block[-1:]])
            old += horizon * had
            new += horizon * has
        return guess
