"""
The MPC QP on DAQP, a dual active-set solver for dense QPs, in condensed form.

The problem is that of :mod:`koopman_nav.mpc.model` with the states eliminated
(:mod:`koopman_nav.mpc.condensed`, only the rows in use): 3 H inputs and up to 2 H slacks,
the acceleration rows and one row per active obstacle and step. DAQP solves it exactly (to
its primal tolerance, no ADMM tolerance on the cost). One DAQP workspace (``daqp.Model``) is
kept while the QP's dimensions stay the same (the same obstacles and floor rows in use): each
step only updates its data, which keeps the factorisation of P and starts from the previous
step's active set. When the dimensions change, the workspace is set up anew, warm-started from
the previous solution shifted one step. DAQP stops on its iteration limit ``daqp_max_iter``
only, never on a wall clock, so a loaded machine gets the same plan as an idle one.
"""

from __future__ import annotations

import daqp
from koopman_nav.mpc.condensed import CondensedQp, Condenser
from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import QpData, QpSolution
import numpy as np
from numpy.typing import NDArray

WARM_STARTS = ('shift', 'previous', 'cold')
# DAQP's exit flags (daqp/include/constants.h).
EXIT_FLAGS = {1: 'optimal', 2: 'soft optimal', -1: 'infeasible', -2: 'cycling',
              -3: 'unbounded', -4: 'iteration limit', -5: 'nonconvex',
              -6: 'overdetermined initial active set'}
_SOLVED_FLAGS = (1,)
# DAQP's infinity: bounds at or beyond it are never activated.
_DAQP_INF = 1.0e30


class DaqpBackend:
    """
    The MPC QP solved by DAQP each step.

    Args:
    ----
    config: the planner's configuration (``daqp_max_iter``, ``daqp_primal_tol``).

    """

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        self._condenser = Condenser(config)
        self._horizon = config.horizon_steps
        self._previous: tuple[NDArray[np.float64], CondensedQp] | None = None
        self._model: daqp.Model | None = None
        self._shape: tuple[int, int] | None = None

    def solve(self, data: QpData, warm_start: str = 'shift') -> QpSolution:
        """
        Build the condensed QP of one step and solve it.

        Args:
        ----
        data: the step's QP data.
        warm_start: 'shift' or 'previous' (the previous step's active set, or, when the
            dimensions changed, the previous solution one step on or as it is) or 'cold'. A
            warm start that fails is retried cold.

        Returns
        -------
        The solution; NaN arrays when DAQP returned none.

        """
        if warm_start not in WARM_STARTS:
            raise ValueError(f'warm_start: expected one of {WARM_STARTS}, got {warm_start!r}')
        qp = self._condenser.build(data)
        guess = None
        if self._previous is not None and warm_start != 'cold':
            z, previous_qp = self._previous
            if warm_start == 'shift':
                guess = self._condenser.guess(z, previous_qp, qp)
            elif z.size == qp.c.size:
                guess = z
        warm = warm_start != 'cold' and self._previous is not None
        z, flag, info = self._daqp(qp, guess, warm)
        iterations, solver_time = int(info['iterations']), float(info['solve_time'])
        if flag not in _SOLVED_FLAGS and warm:
            z, flag, info = self._daqp(qp, None, False)
            iterations += int(info['iterations'])
            solver_time += float(info['solve_time'])
        solved = flag in _SOLVED_FLAGS and z.shape == qp.c.shape and bool(
            np.all(np.isfinite(z)))
        self._previous = (z.copy(), qp) if solved else None
        if not solved:
            z = np.full(qp.c.size, np.nan)
        states, inputs, slacks, floor_slacks = self._condenser.unpack(qp, z, data)
        multipliers = None
        if solved and self.config.max_obstacles:
            lam = np.asarray(info['lam'], dtype=np.float64)[qp.c.size:]
            multipliers = np.zeros((self.config.max_obstacles, self._horizon + 1))
            if qp.has_slacks:
                multipliers[qp.slots, 1:] = np.abs(lam[qp.obstacle_rows]).reshape(
                    qp.slots.size, self._horizon)
        return QpSolution(states=states, inputs=inputs, slacks_m=slacks, solved=solved,
                          status=EXIT_FLAGS.get(flag, f'exit flag {flag}'),
                          iterations=iterations, solver_time_s=solver_time,
                          multipliers=multipliers, floor_slacks_m=floor_slacks)

    def _daqp(self, qp: CondensedQp, guess: NDArray[np.float64] | None, warm: bool
              ) -> tuple[NDArray[np.float64], int, dict]:
        """
        Solve ``qp`` with DAQP.

        An update of the kept workspace when ``warm`` and the dimensions are unchanged, else a
        new workspace (from ``guess`` if given).
        """
        upper = np.minimum(np.concatenate([qp.upper, qp.g_upper]), _DAQP_INF)
        lower = np.maximum(np.concatenate([qp.lower, qp.g_lower]), -_DAQP_INF)
        matrix = np.ascontiguousarray(qp.g_matrix)
        settings = {'iter_limit': self.config.daqp_max_iter,
                    'primal_tol': self.config.daqp_primal_tol, 'time_limit': 0.0}
        if warm and self._model is not None and matrix.shape == self._shape:
            self._model.settings = settings
            self._model.update(f=qp.c, A=matrix, bupper=upper, blower=lower)
        else:
            self._model, self._shape = daqp.Model(), matrix.shape
            self._model.settings = settings
            options = {} if guess is None else {'primal_start': guess}
            flag, _ = self._model.setup(qp.p_matrix, qp.c, matrix, upper, lower,
                                        np.zeros(upper.size, dtype=np.int32), **options)
            if flag < 0:
                return (np.full(qp.c.size, np.nan), int(flag),
                        {'iterations': 0, 'solve_time': 0.0})
        z, _, flag, info = self._model.solve()
        return np.asarray(z, dtype=np.float64), int(flag), info

    def forget(self) -> None:
        """Drop the stored solution and workspace, so the next solve starts cold."""
        self._previous = None
        self._model = None
