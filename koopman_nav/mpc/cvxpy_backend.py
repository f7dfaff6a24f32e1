"""
The MPC QP written in CVXPY with Parameters (DPP): built once, re-solved every step.

The same problem as :mod:`koopman_nav.mpc.osqp_backend` (see :mod:`koopman_nav.mpc.model`),
kept as the independent oracle of the tests and as the paper's baseline tool in the benchmark.
Everything that changes per step is a ``cp.Parameter`` entering affinely (the normals multiply
the position variables, which DPP allows), so CVXPY compiles the problem on the first solve and
only re-fills the solver's data afterwards. Unused obstacle slots get zero normals and zero
offsets, 0 + s_mu >= 0, which every slack meets (without any obstacle the slacks are 0 and
cost nothing, as in the OSQP backend). The altitude floor z_mu + f_mu >= z_min (mu = 0..H, f its
own slacks) is always written when ``altitude_floor`` is true (z_min a Parameter); the OSQP
backend's switching off of floor rows out of reach does not change the solution, so the two
still solve the same problem.
"""

from __future__ import annotations

import cvxpy as cp
from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import (discretize, INPUT_DIM, QpData, QpSolution, stage_weights,
                                   STATE_DIM)
import numpy as np

_OPTIMAL = (cp.OPTIMAL,)
# [m] how far below z_0 the floor Parameter is put on a step without a floor: farther than
# any horizon flies (v_max H Ts is metres), so the floor rows cannot bind.
_UNREACHABLE_FLOOR_M = 1.0e4


class CvxpyBackend:
    """
    The MPC QP as one DPP CVXPY problem.

    Args:
    ----
    config: the planner's configuration (``cvxpy_solver`` chooses the solver).
    hard_obstacles: write the obstacle constraints without slacks (the hard problem, which may
        be infeasible); the tests use it to check that the soft problem's penalty is exact.
    hard_floor: the same for the altitude floor (z_mu >= z_min, mu = 1..H, without slacks).

    """

    def __init__(self, config: MpcConfig, hard_obstacles: bool = False,
                 hard_floor: bool = False) -> None:
        self.config = config
        horizon, slots = config.horizon_steps, config.max_obstacles
        self._horizon, self._slots = horizon, slots
        a_matrix, b_matrix = discretize(np.asarray(config.model_gain_per_s), config.ts)
        gain = np.asarray(config.velocity_gain_per_s)[:, None]
        v_max = np.asarray(config.max_velocity_m_s)[:, None]

        self._state = cp.Parameter(STATE_DIM, name='state')
        self._reference = cp.Parameter(3, name='reference')
        self._velocity_bounds = cp.Parameter((3, horizon), nonneg=True, name='velocity_bounds')
        self._acceleration_bounds = cp.Parameter((3, horizon), nonneg=True,
                                                 name='acceleration_bounds')
        self._normals = [cp.Parameter((slots, 3), name=f'normals_{step}')
                         for step in range(horizon + 1)] if slots else []
        self._offsets = cp.Parameter((slots, horizon + 1), name='offsets') if slots else None
        self._floor = cp.Parameter(name='floor') if config.altitude_floor else None

        states = cp.Variable((STATE_DIM, horizon + 1), name='states')
        inputs = cp.Variable((INPUT_DIM, horizon), name='inputs')
        self._states_var, self._inputs_var = states, inputs
        self._slacks_var = (cp.Variable(horizon + 1, nonneg=True, name='slacks')
                            if slots and not hard_obstacles else None)
        self._floor_slacks_var = (cp.Variable(horizon + 1, nonneg=True, name='floor_slacks')
                                  if self._floor is not None and not hard_floor else None)

        weights = np.sqrt(stage_weights(config)[None, :]
                          * np.asarray(config.position_weight)[:, None])
        reference = cp.reshape(self._reference, (3, 1), order='F') @ np.ones((1, horizon + 1))
        tracking = cp.sum_squares(cp.multiply(weights, states[:3, :] - reference))
        previous = cp.hstack([cp.reshape(self._state[3:], (3, 1), order='F'),
                              inputs[:, :-1]])
        rate_weight = np.sqrt(np.asarray(config.input_rate_weight))[:, None]
        rate = cp.sum_squares(cp.multiply(rate_weight, inputs - previous))
        objective = tracking + rate
        if self._slacks_var is not None:
            objective = (objective + config.slack_weight * cp.sum(self._slacks_var)
                         + config.slack_quadratic_weight * cp.sum_squares(self._slacks_var))
        if self._floor_slacks_var is not None:
            objective = (objective + config.slack_weight * cp.sum(self._floor_slacks_var)
                         + config.slack_quadratic_weight
                         * cp.sum_squares(self._floor_slacks_var))

        constraints = [
            states[:, 0] == self._state,
            states[:, 1:] == a_matrix @ states[:, :-1] + b_matrix @ inputs,
            cp.abs(states[3:, 1:]) <= self._velocity_bounds,
            cp.abs(cp.multiply(gain, inputs - states[3:, :-1])) <= self._acceleration_bounds,
            cp.abs(inputs) <= np.broadcast_to(v_max, (3, horizon)),
        ]
        self._obstacle_constraints = []
        offsets = self._offsets
        if offsets is not None:  # there are obstacle slots
            for step in range(horizon + 1):
                lhs = self._normals[step] @ states[:3, step]
                if self._slacks_var is not None:
                    lhs = lhs + self._slacks_var[step]
                self._obstacle_constraints.append(lhs >= offsets[:, step])
        self._floor_constraint = None
        if self._floor_slacks_var is not None:
            self._floor_constraint = states[2, :] + self._floor_slacks_var >= self._floor
        elif self._floor is not None:
            self._floor_constraint = states[2, 1:] >= self._floor
        floor_constraints = [self._floor_constraint] if self._floor_constraint is not None else []
        self._problem = cp.Problem(cp.Minimize(objective),
                                   constraints + self._obstacle_constraints + floor_constraints)
        # cvxpy's caching decorator hides is_dcp's dpp argument from type checkers.
        if not self._problem.is_dcp(dpp=True):  # type: ignore[call-arg]
            raise RuntimeError('the CVXPY MPC problem is not DPP; it would be recompiled '
                               'every step')

    def solve(self, data: QpData, warm_start: str = 'shift') -> QpSolution:
        """
        Fill the Parameters with one step's data and solve.

        Args:
        ----
        data: the step's QP data.
        warm_start: accepted for interface parity with the OSQP backend; CLARABEL (interior
            point) does not warm-start.

        """
        self._state.value = data.state
        self._reference.value = data.reference
        self._velocity_bounds.value = data.velocity_bounds_m_s[1:].T
        self._acceleration_bounds.value = data.acceleration_bounds_m_s2.T
        if self._offsets is not None:  # there are obstacle slots
            active = data.active[:, None]
            normals = np.where(active[:, :, None], data.normals, 0.0)
            for step, parameter in enumerate(self._normals):
                parameter.value = normals[:, step, :]
            self._offsets.value = np.where(active, data.offsets_m, 0.0)
        if self._floor is not None:
            # No floor this step (QpData.floor_m None): one no plan can reach.
            self._floor.value = (data.floor_m if data.floor_m is not None
                                 else data.state[2] - _UNREACHABLE_FLOOR_M)
        try:
            self._problem.solve(solver=self.config.cvxpy_solver, warm_start=True)
            status = str(self._problem.status)
        except cp.SolverError as error:
            status = f'solver error: {error}'
        solved = status in _OPTIMAL and self._states_var.value is not None
        horizon, slots = self._horizon, self._slots
        if solved:
            states = np.asarray(self._states_var.value).T.copy()
            inputs = np.asarray(self._inputs_var.value).T.copy()
            slacks = (np.asarray(self._slacks_var.value).copy() if self._slacks_var is not None
                      else np.zeros(horizon + 1))
            multipliers = (np.column_stack([c.dual_value for c in self._obstacle_constraints])
                           if slots else np.zeros((0, horizon + 1)))
            floor_slacks, floor_multipliers = self._floor_solution(data)
        else:
            states = np.full((horizon + 1, STATE_DIM), np.nan)
            inputs = np.full((horizon, INPUT_DIM), np.nan)
            slacks = np.full(horizon + 1, np.nan)
            multipliers = None
            floor_slacks = None if self._floor is None else np.full(horizon + 1, np.nan)
            floor_multipliers = None
        stats = self._problem.solver_stats
        iterations = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        solver_time = (float(stats.solve_time) if stats is not None and stats.solve_time
                       else float('nan'))
        return QpSolution(states=states, inputs=inputs, slacks_m=slacks, solved=bool(solved),
                          status=status, iterations=iterations, solver_time_s=solver_time,
                          multipliers=multipliers, floor_slacks_m=floor_slacks,
                          floor_multipliers=floor_multipliers)

    def _floor_solution(self, data: QpData) -> tuple[np.ndarray | None, np.ndarray | None]:
        """
        Return the floor's slacks and multipliers (H + 1,) of a solved problem.

        None without a floor; the hard floor's slacks are zero, its multiplier at mu = 0 is zero.
        """
        if self._floor_constraint is None or data.floor_m is None:
            return None, None
        duals = np.asarray(self._floor_constraint.dual_value, dtype=np.float64).ravel()
        if self._floor_slacks_var is not None:
            return np.asarray(self._floor_slacks_var.value).copy(), duals
        return np.zeros(self._horizon + 1), np.concatenate([[0.0], duals])

    def forget(self) -> None:
        """Interface parity with the OSQP backend: CVXPY keeps no guess worth dropping."""
