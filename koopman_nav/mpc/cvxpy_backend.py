"""The MPC QP written in CVXPY with Parameters (DPP): built once, re-solved every step.

The same problem as :mod:`koopman_nav.mpc.osqp_backend` (see :mod:`koopman_nav.mpc.model`),
kept as the independent oracle of the tests and as the paper's baseline tool in the benchmark.
Everything that changes per step is a ``cp.Parameter`` entering affinely (the normals multiply
the position variables, which DPP allows), so CVXPY compiles the problem on the first solve and
only re-fills the solver's data afterwards. Unused obstacle slots get zero normals and zero
offsets, 0 + s_mu >= 0, which every slack meets (without any obstacle the slacks are 0 and
cost nothing, as in the OSQP backend).
"""

from __future__ import annotations

import cvxpy as cp
import numpy as np

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import (
    INPUT_DIM, STATE_DIM, QpData, QpSolution, discretize, stage_weights)

_OPTIMAL = (cp.OPTIMAL,)


class CvxpyBackend:
    """The MPC QP as one DPP CVXPY problem.

    Args
    ----
    config: the planner's configuration (``cvxpy_solver`` chooses the solver).
    hard_obstacles: write the obstacle constraints without slacks (the hard problem, which may
        be infeasible); the tests use it to check that the soft problem's penalty is exact.
    """

    def __init__(self, config: MpcConfig, hard_obstacles: bool = False) -> None:
        self.config = config
        horizon, slots = config.horizon_steps, config.max_obstacles
        self._horizon, self._slots = horizon, slots
        a_matrix, b_matrix = discretize(np.asarray(config.velocity_gain_per_s), config.ts)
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

        states = cp.Variable((STATE_DIM, horizon + 1), name='states')
        inputs = cp.Variable((INPUT_DIM, horizon), name='inputs')
        self._states_var, self._inputs_var = states, inputs
        self._slacks_var = (cp.Variable(horizon + 1, nonneg=True, name='slacks')
                            if slots and not hard_obstacles else None)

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

        constraints = [
            states[:, 0] == self._state,
            states[:, 1:] == a_matrix @ states[:, :-1] + b_matrix @ inputs,
            cp.abs(states[3:, 1:]) <= self._velocity_bounds,
            cp.abs(cp.multiply(gain, inputs - states[3:, :-1])) <= self._acceleration_bounds,
            cp.abs(inputs) <= np.broadcast_to(v_max, (3, horizon)),
        ]
        self._obstacle_constraints = []
        for step in range(horizon + 1 if slots else 0):
            lhs = self._normals[step] @ states[:3, step]
            if self._slacks_var is not None:
                lhs = lhs + self._slacks_var[step]
            self._obstacle_constraints.append(lhs >= self._offsets[:, step])
        self._problem = cp.Problem(cp.Minimize(objective),
                                   constraints + self._obstacle_constraints)
        if not self._problem.is_dcp(dpp=True):
            raise RuntimeError('the CVXPY MPC problem is not DPP; it would be recompiled '
                               'every step')

    def solve(self, data: QpData, warm_start: str = 'shift') -> QpSolution:
        """Fill the Parameters with one step's data and solve.

        Args
        ----
        data: the step's QP data.
        warm_start: accepted for interface parity with the OSQP backend; CLARABEL (interior
            point) does not warm-start.
        """
        self._state.value = data.state
        self._reference.value = data.reference
        self._velocity_bounds.value = data.velocity_bounds_m_s[1:].T
        self._acceleration_bounds.value = data.acceleration_bounds_m_s2.T
        if self._slots:
            active = data.active[:, None]
            normals = np.where(active[:, :, None], data.normals, 0.0)
            for step, parameter in enumerate(self._normals):
                parameter.value = normals[:, step, :]
            self._offsets.value = np.where(active, data.offsets_m, 0.0)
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
        else:
            states = np.full((horizon + 1, STATE_DIM), np.nan)
            inputs = np.full((horizon, INPUT_DIM), np.nan)
            slacks = np.full(horizon + 1, np.nan)
            multipliers = None
        stats = self._problem.solver_stats
        iterations = int(stats.num_iters) if stats is not None and stats.num_iters else 0
        solver_time = (float(stats.solve_time) if stats is not None and stats.solve_time
                       else float('nan'))
        return QpSolution(states=states, inputs=inputs, slacks_m=slacks, solved=bool(solved),
                          status=status, iterations=iterations, solver_time_s=solver_time,
                          multipliers=multipliers)

    def forget(self) -> None:
        """Interface parity with the OSQP backend: CVXPY keeps no guess worth dropping."""
