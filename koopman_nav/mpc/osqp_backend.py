"""The MPC QP on OSQP: sparse, set up once, only q, l, u and the values of A updated per step.

Decision vector z = [x_0 .. x_H (6 each), u_0 .. u_{H-1} (3 each), s_i,mu (M_max (H + 1))],
constraint rows in the order

    initial state and dynamics (6 (H + 1), equalities), velocity bounds mu = 1..H (3 H),
    acceleration bounds (3 H), input bounds (3 H), obstacle half-spaces (M_max (H + 1)),
    slack signs (M_max (H + 1)).

The obstacle rows are allocated for M_max obstacles once; each step writes the selected normals
into their entries of A (the sparsity pattern never changes) and switches unused rows off with
infinite bounds. The QP is solved in the frame centred at the current position p_0 (the
problem is translation invariant, and small numbers keep OSQP's relative tolerances
meaningful). The solver is warm-started from the previous solution shifted by one step
(the obstacle slots are assumed to keep their order, as the tracker's ids do; if they do not,
the warm start is only worse, never wrong).
"""

from __future__ import annotations

import osqp
import numpy as np
from numpy.typing import NDArray
import scipy.sparse as sparse

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import (
    INPUT_DIM, STATE_DIM, QpData, QpSolution, discretize, stage_weights)
from koopman_nav.mpc.polytope import DODECAHEDRON_NORMALS

WARM_STARTS = ('shift', 'previous', 'cold')
_SOLVED = osqp.SolverStatus.OSQP_SOLVED


class OsqpBackend:
    """The MPC QP as one OSQP problem, built for H and M_max in the constructor.

    Args
    ----
    config: the planner's configuration.
    """

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        horizon = config.horizon_steps
        self._horizon = horizon
        self._slots = config.max_obstacles
        self._a_matrix, self._b_matrix = discretize(np.asarray(config.velocity_gain_per_s),
                                                    config.ts)
        self._n_states = STATE_DIM * (horizon + 1)
        self._n_inputs = INPUT_DIM * horizon
        self._n_slacks = self._slots * (horizon + 1)
        self._n = self._n_states + self._n_inputs + self._n_slacks
        self._build_cost()
        self._build_constraints()
        self._solver = osqp.OSQP()
        self._solver.setup(self._p_matrix, self._q.copy(), self._constraints, self._lower.copy(),
                           self._upper.copy(), verbose=False, warm_starting=True,
                           polishing=config.polishing, eps_abs=config.eps_abs,
                           eps_rel=config.eps_rel, max_iter=config.max_iter, rho=config.osqp_rho,
                           time_limit=config.time_limit_s)
        self._previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._v_max = np.asarray(config.max_velocity_m_s)
        self._origin = np.zeros(3)

    # --- set-up --------------------------------------------------------------------------

    def _x_index(self, step: int | NDArray[np.int64], axis: int | NDArray[np.int64]
                 ) -> NDArray[np.int64]:
        return np.asarray(STATE_DIM * step + axis)

    def _u_index(self, step: int | NDArray[np.int64], axis: int | NDArray[np.int64]
                 ) -> NDArray[np.int64]:
        return np.asarray(self._n_states + INPUT_DIM * step + axis)

    def _build_cost(self) -> None:
        """P (upper triangle) and the constant part of q: 0.5 z^T P z + q^T z."""
        config, horizon = self.config, self._horizon
        weights = stage_weights(config)
        q_diag = np.asarray(config.position_weight)
        rate = np.asarray(config.input_rate_weight)
        rows, cols, values = [], [], []
        for step in range(horizon + 1):
            for axis in range(3):
                index = int(self._x_index(step, axis))
                rows.append(index)
                cols.append(index)
                values.append(2.0 * weights[step] * q_diag[axis])
        # sum_mu R (u_mu - u_{mu-1})^2, u_{-1} = v_0 (its linear part goes into q).
        for step in range(horizon):
            for axis in range(3):
                index = int(self._u_index(step, axis))
                diagonal = 2.0 if step < horizon - 1 else 1.0
                rows.append(index)
                cols.append(index)
                values.append(2.0 * rate[axis] * diagonal)
                if step > 0:
                    rows.append(int(self._u_index(step - 1, axis)))
                    cols.append(index)
                    values.append(-2.0 * rate[axis])
        # w ||s||^2 on the slacks: 0.5 z^T P z puts 2 w on their diagonal.
        slack_start = self._n_states + self._n_inputs
        for index in range(slack_start, self._n):
            rows.append(index)
            cols.append(index)
            values.append(2.0 * config.slack_quadratic_weight)
        self._p_matrix = sparse.csc_matrix((values, (rows, cols)), shape=(self._n, self._n))
        self._q = np.zeros(self._n)
        self._q[self._n_states + self._n_inputs:] = config.slack_weight

    def _build_constraints(self) -> None:
        config, horizon, slots = self.config, self._horizon, self._slots
        a_matrix, b_matrix = self._a_matrix, self._b_matrix
        gain = np.asarray(config.velocity_gain_per_s)
        v_max = np.asarray(config.max_velocity_m_s)
        rows: list[int] = []
        cols: list[int] = []
        values: list[float] = []

        def add(row: int, col: int, value: float) -> None:
            rows.append(row)
            cols.append(col)
            values.append(value)

        # x_0 = x(k); x_{mu+1} - A x_mu - B u_mu = 0.
        for k in range(STATE_DIM):
            add(k, k, 1.0)
        for step in range(horizon):
            base = STATE_DIM * (step + 1)
            for k in range(STATE_DIM):
                add(base + k, int(self._x_index(step + 1, k)), 1.0)
                for j in np.flatnonzero(a_matrix[k]):
                    add(base + k, int(self._x_index(step, j)), -a_matrix[k, j])
                for j in np.flatnonzero(b_matrix[k]):
                    add(base + k, int(self._u_index(step, j)), -b_matrix[k, j])
        row = self._n_states
        self._velocity_rows = slice(row, row + 3 * horizon)
        for step in range(1, horizon + 1):
            for axis in range(3):
                add(row, int(self._x_index(step, 3 + axis)), 1.0)
                row += 1
        self._acceleration_rows = slice(row, row + 3 * horizon)
        for step in range(horizon):
            for axis in range(3):
                add(row, int(self._u_index(step, axis)), gain[axis])
                add(row, int(self._x_index(step, 3 + axis)), -gain[axis])
                row += 1
        input_rows = slice(row, row + 3 * horizon)
        for step in range(horizon):
            for axis in range(3):
                add(row, int(self._u_index(step, axis)), 1.0)
                row += 1
        self._obstacle_rows = slice(row, row + slots * (horizon + 1))
        # Placeholder normals (unit, like the real ones, so OSQP's scaling fits them); the
        # entries are tagged so their positions in the CSC data can be found below.
        normal_entries = []
        slack_base = self._n_states + self._n_inputs
        for slot in range(slots):
            for step in range(horizon + 1):
                for axis in range(3):
                    normal_entries.append(len(values))
                    add(row, int(self._x_index(step, axis)), DODECAHEDRON_NORMALS[0, axis])
                add(row, slack_base + slot * (horizon + 1) + step, 1.0)
                row += 1
        slack_rows = slice(row, row + slots * (horizon + 1))
        for index in range(slots * (horizon + 1)):
            add(row, slack_base + index, 1.0)
            row += 1
        self._m = row
        tags = np.arange(1, len(values) + 1, dtype=np.float64)
        tagged = sparse.csc_matrix((tags, (rows, cols)), shape=(self._m, self._n))
        tagged.sort_indices()
        order = tagged.data.astype(np.int64) - 1  # CSC position -> entry number
        position = np.empty_like(order)
        position[order] = np.arange(order.size)
        self._ax = np.asarray(values)[order]
        self._normal_positions = position[np.asarray(normal_entries, dtype=np.int64)].reshape(
            slots, horizon + 1, 3)
        self._constraints = sparse.csc_matrix((self._ax.copy(), tagged.indices, tagged.indptr),
                                              shape=(self._m, self._n))
        self._lower = np.zeros(self._m)
        self._upper = np.zeros(self._m)
        self._lower[input_rows] = -np.tile(v_max, horizon)
        self._upper[input_rows] = np.tile(v_max, horizon)
        self._lower[self._obstacle_rows] = -np.inf
        self._upper[self._obstacle_rows] = np.inf
        self._lower[slack_rows] = 0.0
        self._upper[slack_rows] = np.inf
        self._normals_written = False

    # --- per step ------------------------------------------------------------------------

    def _update(self, data: QpData) -> None:
        """Write one step's data into q, l, u and A, in the frame centred at p_0."""
        config, horizon = self.config, self._horizon
        origin = data.state[:3]
        state = data.state.copy()
        state[:3] = 0.0
        reference = data.reference - origin
        offsets_m = data.offsets_m - data.normals @ origin
        weights = stage_weights(config)
        q = self._q.copy()
        # Unused slots: no cost on their slack (it is pinned to nothing but s >= 0), so the
        # penalty weight does not dominate OSQP's cost scaling when few obstacles are present.
        slack_cost = q[self._n_states + self._n_inputs:].reshape(self._slots, horizon + 1)
        slack_cost[~data.active] = 0.0
        position_gradient = (-2.0 * weights[:, None] * np.asarray(config.position_weight)
                             * reference)
        q[:self._n_states].reshape(horizon + 1, STATE_DIM)[:, :3] = position_gradient
        q[self._n_states:self._n_states + 3] = (-2.0 * np.asarray(config.input_rate_weight)
                                                * data.state[3:])
        lower, upper = self._lower, self._upper
        lower[:STATE_DIM] = state
        upper[:STATE_DIM] = state
        # v_{mu+1} = c v_mu + (1 - c) u_mu (c = exp(-K Ts)) is a convex combination, so with
        # |u| <= v_max and |v_0| <= v_max every |v_mu| <= v_max already: those rows would only
        # duplicate the active input bounds, a degenerate active set that defeats polishing.
        # They are switched off then, and kept (with the braking envelope) when |v_0| > v_max.
        velocity_bounds = data.velocity_bounds_m_s[1:].copy()
        implied = np.abs(data.state[3:]) <= self._v_max
        velocity_bounds[:, implied] = np.inf
        lower[self._velocity_rows] = -velocity_bounds.ravel()
        upper[self._velocity_rows] = velocity_bounds.ravel()
        lower[self._acceleration_rows] = -data.acceleration_bounds_m_s2.ravel()
        upper[self._acceleration_rows] = data.acceleration_bounds_m_s2.ravel()
        offsets = np.where(data.active[:, None], offsets_m, -np.inf)
        lower[self._obstacle_rows] = offsets.ravel()
        if self._slots and (data.active.any() or self._normals_written):
            normals = np.where(data.active[:, None, None], data.normals, DODECAHEDRON_NORMALS[0])
            self._ax[self._normal_positions] = normals
            self._solver.update(q=q, l=lower, u=upper, Ax=self._ax)
            self._normals_written = bool(data.active.any())
        else:
            self._solver.update(q=q, l=lower, u=upper)

    def _shifted(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """The previous primal and dual solution moved one step on, the last step repeated."""
        if self._previous is None:
            return None
        z, y = self._previous
        horizon, slots = self._horizon, self._slots
        n_x, n_u = self._n_states, self._n_inputs
        states = z[:n_x].reshape(horizon + 1, STATE_DIM)
        inputs = z[n_x:n_x + n_u].reshape(horizon, INPUT_DIM)
        slacks = z[n_x + n_u:].reshape(slots, horizon + 1)
        last = self._a_matrix @ states[-1] + self._b_matrix @ inputs[-1]
        z_new = np.concatenate([
            np.vstack([states[1:], last]).ravel(), _shift(inputs, 0).ravel(),
            _shift(slacks, 1).ravel()])
        y_new = y.copy()
        blocks = [(slice(0, n_x), (horizon + 1, STATE_DIM), 0),
                  (self._velocity_rows, (horizon, 3), 0),
                  (self._acceleration_rows, (horizon, 3), 0),
                  (slice(self._acceleration_rows.stop, self._obstacle_rows.start),
                   (horizon, 3), 0),
                  (self._obstacle_rows, (slots, horizon + 1), 1),
                  (slice(self._obstacle_rows.stop, self._m), (slots, horizon + 1), 1)]
        for rows, shape, axis in blocks:
            y_new[rows] = _shift(y[rows].reshape(shape), axis).ravel()
        return z_new, y_new

    def solve(self, data: QpData, warm_start: str = 'shift') -> QpSolution:
        """Update the QP with one step's data and solve it.

        Args
        ----
        data: the step's QP data.
        warm_start: 'shift' (the previous solution one step on, the receding-horizon guess),
            'previous' (the previous solution as it is) or 'cold' (zeros). Without a previous
            solved QP every choice starts cold.

        Returns
        -------
        The solution; NaN arrays when OSQP returned none.
        """
        if warm_start not in WARM_STARTS:
            raise ValueError(f'warm_start: expected one of {WARM_STARTS}, got {warm_start!r}')
        self._update(data)
        guess = None
        if warm_start == 'shift':
            guess = self._shifted()
        elif warm_start == 'previous':
            guess = self._previous
        origin = data.state[:3].copy()
        if guess is None:
            guess = (np.zeros(self._n), np.zeros(self._m))
        else:
            # The previous solution lives in the frame of the previous p_0.
            z_guess = guess[0].copy()
            positions = z_guess[:self._n_states].reshape(self._horizon + 1, STATE_DIM)[:, :3]
            positions += self._origin - origin
            z_guess[:STATE_DIM] = data.state
            z_guess[:3] = 0.0
            guess = (z_guess, guess[1])
        self._origin = origin
        self._solver.warm_start(x=guess[0], y=guess[1])
        result = self._solver.solve(raise_error=False)
        info = result.info
        solved = info.status_val == _SOLVED
        z = np.asarray(result.x, dtype=np.float64)
        y = np.asarray(result.y, dtype=np.float64)
        finite = z.shape == (self._n,) and bool(np.all(np.isfinite(z)))
        if solved and finite and np.all(np.isfinite(y)):
            self._previous = (z.copy(), y.copy())
        else:
            self._previous = None
        if not finite:
            z = np.full(self._n, np.nan)
        n_x, n_u = self._n_states, self._n_inputs
        states = z[:n_x].reshape(self._horizon + 1, STATE_DIM).copy()
        states[:, :3] += origin
        return QpSolution(
            states=states,
            inputs=z[n_x:n_x + n_u].reshape(self._horizon, INPUT_DIM),
            slacks_m=z[n_x + n_u:].reshape(self._slots, self._horizon + 1),
            solved=bool(solved), status=str(info.status), iterations=int(info.iter),
            solver_time_s=float(info.solve_time + info.polish_time))

    def forget(self) -> None:
        """Drop the stored solution, so the next solve starts cold."""
        self._previous = None


def _shift(array: NDArray[np.float64], axis: int) -> NDArray[np.float64]:
    """``array`` moved one place back along ``axis``, its last entry repeated."""
    shifted = np.roll(array, -1, axis=axis)
    if axis == 0:
        shifted[-1] = array[-1]
    else:
        shifted[:, -1] = array[:, -1]
    return shifted
