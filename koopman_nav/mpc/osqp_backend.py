"""
The MPC QP on OSQP: sparse, set up once, only q, l, u and the values of A updated per step.

Decision vector z = [x_0 .. x_H (6 each), u_0 .. u_{H-1} (3 each), s~_1 .. s~_H (the slacks
shared by the obstacles of a step), f~_1 .. f~_H (the altitude floor's slacks)], constraint
rows in the order

    initial state and dynamics (6 (H + 1), equalities), velocity bounds mu = 1..H (3 H),
    acceleration bounds (3 H), input bounds (3 H), obstacle half-spaces mu = 1..H (M_max H),
    slack signs (H), floor z_mu + f_mu >= z_min mu = 1..H (H), floor slack signs (H).

(The obstacle slacks and rows are left out with M_max = 0, the floor's with ``altitude_floor``
false.) The floor rows have constant entries; only their lower bounds change. When the floor
lies below the lowest altitude the horizon can reach, z_0 - Ts sum_{mu < H} b_mu,z (each step's
position change is the integral of a velocity within b_mu), they cannot bind: they are
switched off with infinite bounds and the floor slacks get no cost, as the obstacle slacks get
none without obstacles, so a flight far above the floor solves the QP it solved without one.

The obstacle rows are allocated for M_max obstacles once; each step writes the selected normals
into their entries of A (the sparsity pattern never changes; A is only rewritten, which costs
OSQP a refactorisation, when a normal has changed) and switches unused rows off with infinite
bounds. The QP is solved in the frame centred at the current position p_0 (the problem is
translation invariant, and small numbers keep OSQP's relative tolerances meaningful). The
solver is warm-started from the previous primal and dual solution shifted by one step (the
obstacle slots are assumed to keep their order, as the tracker's ids do; if they do not, the
warm start is only worse, never wrong).

Two differences from the QP as written in :mod:`koopman_nav.mpc.model`, neither of which
changes its solution:

* The rows of mu = 0 are left out: p_0 is fixed, so their slack is a constant,
  s_0 = max(0, max_i d_i + eta_i,0^T p_i,0 - eta_i,0^T p_0) (the smallest slack the rows
  allow; the penalty only grows with s), and so is the floor's, f_0 = max(0, z_min - z_0).
  They are computed, not solved for, and enter the cost.
* The slacks are solved for in the unit ``slack_unit_m``: s = slack_unit_m s~. With s in
  metres, the penalty's linear cost rho = 1e3 is 10 to 50 times the tracking gradients
  (2 w_mu Q |r - p|: 100 at the terminal stage, 20 at the others, with the goal clipped to
  10 m), and OSQP, which scales the whole cost by 1 / ||q||_inf, then sees the tracking part of
  the problem as almost flat, so its relative tolerances do not resolve it
  (docs/design/mpc.md, "Slack unit").

Each solve runs at ``eps_abs``/``eps_rel``; when it ends with a primal residual above
``max_primal_residual_m`` (polishing missed the active set, and eps_rel times row values of
a few metres leaves millimetres; how often: docs/design/mpc.md, "OSQP tolerances"), OSQP continues
from its iterate at ``refine_eps`` (within what is left of the time budget; should that fail,
the first solution is kept), which bounds the constraint violations of the returned plan.
"""

from __future__ import annotations

from typing import Any

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import (discretize, INPUT_DIM, QpData, QpSolution, stage_weights,
                                   STATE_DIM)
from koopman_nav.mpc.polytope import DODECAHEDRON_NORMALS
import numpy as np
from numpy.typing import NDArray
import osqp
import scipy.sparse as sparse

WARM_STARTS = ('shift', 'previous', 'cold')
_SOLVED = osqp.SolverStatus.OSQP_SOLVED
# Placeholder normal of the unused slots (unit, like the real ones, so OSQP's scaling fits
# them); every component is non-zero, so no entry of the pattern starts as an exact zero.
_PLACEHOLDER_NORMAL = DODECAHEDRON_NORMALS[0] + np.array([1.0, 0.0, 0.0])
_PLACEHOLDER_NORMAL = _PLACEHOLDER_NORMAL / np.linalg.norm(_PLACEHOLDER_NORMAL)


class OsqpBackend:
    """
    The MPC QP as one OSQP problem, built for H and M_max in the constructor.

    Args:
    ----
    config: the planner's configuration.

    """

    def __init__(self, config: MpcConfig) -> None:
        self.config = config
        horizon = config.horizon_steps
        self._horizon = horizon
        self._slots = config.max_obstacles
        self._slack_unit = config.slack_unit_m
        self._a_matrix, self._b_matrix = discretize(np.asarray(config.model_gain_per_s),
                                                    config.ts)
        self._n_states = STATE_DIM * (horizon + 1)
        self._n_inputs = INPUT_DIM * horizon
        self._n_slacks = horizon if self._slots else 0
        self._n_floor = horizon if config.altitude_floor else 0
        self._n = self._n_states + self._n_inputs + self._n_slacks + self._n_floor
        self._weights = stage_weights(config)
        self._position_weight = np.asarray(config.position_weight)
        self._rate_weight = np.asarray(config.input_rate_weight)
        self._v_max = np.asarray(config.max_velocity_m_s)
        self._build_cost()
        self._build_constraints()
        self._build_shift()
        self._solver = osqp.OSQP()
        self._solver.setup(self._p_matrix, self._q.copy(), self._constraints, self._lower.copy(),
                           self._upper.copy(), verbose=False, warm_starting=True,
                           polishing=config.polishing, eps_abs=config.eps_abs,
                           eps_rel=config.eps_rel, max_iter=config.max_iter, rho=config.osqp_rho,
                           time_limit=config.time_limit_s)
        self._previous: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self._origin = np.zeros(3)

    # --- set-up --------------------------------------------------------------------------

    def _x_index(self, step: int, axis: int) -> int:
        return STATE_DIM * step + axis

    def _u_index(self, step: int, axis: int) -> int:
        return self._n_states + INPUT_DIM * step + axis

    def _build_cost(self) -> None:
        """P (upper triangle) and the constant part of q: 0.5 z^T P z + q^T z."""
        config, horizon = self.config, self._horizon
        rows, cols, values = [], [], []
        for step in range(horizon + 1):
            for axis in range(3):
                index = self._x_index(step, axis)
                rows.append(index)
                cols.append(index)
                values.append(2.0 * self._weights[step] * self._position_weight[axis])
        # sum_mu R (u_mu - u_{mu-1})^2, u_{-1} = v_0 (its linear part goes into q).
        for step in range(horizon):
            for axis in range(3):
                index = self._u_index(step, axis)
                diagonal = 2.0 if step < horizon - 1 else 1.0
                rows.append(index)
                cols.append(index)
                values.append(2.0 * self._rate_weight[axis] * diagonal)
                if step > 0:
                    rows.append(self._u_index(step - 1, axis))
                    cols.append(index)
                    values.append(-2.0 * self._rate_weight[axis])
        # w ||s||^2 = w sigma^2 ||s~||^2 on the slacks (the obstacles' and the floor's):
        # 0.5 z^T P z puts 2 w sigma^2 there.
        self._slack_start = self._n_states + self._n_inputs
        self._floor_start = self._slack_start + self._n_slacks
        for index in range(self._slack_start, self._n):
            rows.append(index)
            cols.append(index)
            values.append(2.0 * config.slack_quadratic_weight * self._slack_unit ** 2)
        self._p_matrix = sparse.csc_matrix((values, (rows, cols)), shape=(self._n, self._n))
        self._q = np.zeros(self._n)
        self._slack_cost = config.slack_weight * self._slack_unit

    def _build_constraints(self) -> None:
        config, horizon, slots = self.config, self._horizon, self._slots
        a_matrix, b_matrix = self._a_matrix, self._b_matrix
        gain = np.asarray(config.velocity_gain_per_s)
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
                add(base + k, self._x_index(step + 1, k), 1.0)
                for j in np.flatnonzero(a_matrix[k]):
                    add(base + k, self._x_index(step, int(j)), -a_matrix[k, j])
                for j in np.flatnonzero(b_matrix[k]):
                    add(base + k, self._u_index(step, int(j)), -b_matrix[k, j])
        row = self._n_states
        self._velocity_rows = slice(row, row + 3 * horizon)
        for step in range(1, horizon + 1):
            for axis in range(3):
                add(row, self._x_index(step, 3 + axis), 1.0)
                row += 1
        self._acceleration_rows = slice(row, row + 3 * horizon)
        for step in range(horizon):
            for axis in range(3):
                add(row, self._u_index(step, axis), gain[axis])
                add(row, self._x_index(step, 3 + axis), -gain[axis])
                row += 1
        self._input_rows = slice(row, row + 3 * horizon)
        for step in range(horizon):
            for axis in range(3):
                add(row, self._u_index(step, axis), 1.0)
                row += 1
        # eta^T p_mu + sigma s~ >= offset, mu = 1..H; the normal entries are tagged so their
        # positions in the CSC data can be found below.
        self._obstacle_rows = slice(row, row + slots * horizon)
        normal_entries = []
        for slot in range(slots):
            for step in range(1, horizon + 1):
                for axis in range(3):
                    normal_entries.append(len(values))
                    add(row, self._x_index(step, axis), _PLACEHOLDER_NORMAL[axis])
                add(row, self._slack_start + step - 1, self._slack_unit)
                row += 1
        self._slack_rows = slice(row, row + self._n_slacks)
        for index in range(self._n_slacks):
            add(row, self._slack_start + index, 1.0)
            row += 1
        # z_mu + sigma f~_mu >= z_min, mu = 1..H, and f~ >= 0.
        self._floor_rows = slice(row, row + self._n_floor)
        for index in range(self._n_floor):
            add(row, self._x_index(index + 1, 2), 1.0)
            add(row, self._floor_start + index, self._slack_unit)
            row += 1
        self._floor_sign_rows = slice(row, row + self._n_floor)
        for index in range(self._n_floor):
            add(row, self._floor_start + index, 1.0)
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
            slots, horizon, 3)
        self._constraints = sparse.csc_matrix((self._ax.copy(), tagged.indices, tagged.indptr),
                                              shape=(self._m, self._n))
        self._lower = np.zeros(self._m)
        self._upper = np.zeros(self._m)
        self._lower[self._input_rows] = -np.tile(self._v_max, horizon)
        self._upper[self._input_rows] = np.tile(self._v_max, horizon)
        self._lower[self._obstacle_rows] = -np.inf
        self._upper[self._obstacle_rows] = np.inf
        self._lower[self._slack_rows] = 0.0
        self._upper[self._slack_rows] = np.inf
        self._lower[self._floor_rows] = -np.inf
        self._upper[self._floor_rows] = np.inf
        self._lower[self._floor_sign_rows] = 0.0
        self._upper[self._floor_sign_rows] = np.inf
        self._written_normals = np.broadcast_to(_PLACEHOLDER_NORMAL, (slots, horizon, 3)).copy()

    def _build_shift(self) -> None:
        """Index maps that move a solution one step on, the last step repeated."""
        horizon, slots = self._horizon, self._slots

        def moved(start: int, shape: tuple[int, int], axis: int) -> NDArray[np.int64]:
            block = start + np.arange(shape[0] * shape[1]).reshape(shape)
            return _shift(block, axis).ravel()

        # The states' map takes x_1..x_H and repeats x_H; _shifted() replaces that last one.
        self._z_shift = np.concatenate([
            moved(0, (horizon + 1, STATE_DIM), 0),
            moved(self._n_states, (horizon, INPUT_DIM), 0),
            moved(self._slack_start, (1, self._n_slacks), 1),
            moved(self._floor_start, (1, self._n_floor), 1)])
        self._y_shift = np.concatenate([
            moved(0, (horizon + 1, STATE_DIM), 0),
            moved(self._velocity_rows.start, (horizon, 3), 0),
            moved(self._acceleration_rows.start, (horizon, 3), 0),
            moved(self._input_rows.start, (horizon, 3), 0),
            moved(self._obstacle_rows.start, (slots, horizon), 1),
            moved(self._slack_rows.start, (1, self._n_slacks), 1),
            moved(self._floor_rows.start, (1, self._n_floor), 1),
            moved(self._floor_sign_rows.start, (1, self._n_floor), 1)])

    # --- per step ------------------------------------------------------------------------

    def _update(self, data: QpData) -> None:
        """Write one step's data into q, l, u and A, in the frame centred at p_0."""
        horizon = self._horizon
        origin = data.state[:3]
        reference = data.reference - origin
        q = self._q
        # Without obstacles no cost on the slacks (they are pinned to nothing but s >= 0), so
        # the penalty weight does not dominate OSQP's cost scaling then.
        q[self._slack_start:self._floor_start] = self._slack_cost if data.active.any() else 0.0
        floor_on = self._floor_active(data)
        q[self._floor_start:] = self._slack_cost if floor_on else 0.0
        q[:self._n_states].reshape(horizon + 1, STATE_DIM)[:, :3] = (
            -2.0 * self._weights[:, None] * self._position_weight * reference)
        q[self._n_states:self._n_states + 3] = -2.0 * self._rate_weight * data.state[3:]
        lower, upper = self._lower, self._upper
        lower[:3] = upper[:3] = 0.0
        lower[3:STATE_DIM] = upper[3:STATE_DIM] = data.state[3:]
        # v_{mu+1} = c v_mu + (1 - c) u_mu (c = exp(-K Ts)) is a convex combination, so with
        # |u| <= v_max and |v_0| <= v_max every |v_mu| <= v_max already: those rows would only
        # duplicate the active input bounds, a degenerate active set that defeats polishing.
        # They are switched off then, and kept (with the braking envelope) when |v_0| > v_max.
        velocity_bounds = data.velocity_bounds_m_s[1:].copy()
        velocity_bounds[:, np.abs(data.state[3:]) <= self._v_max] = np.inf
        lower[self._velocity_rows] = -velocity_bounds.ravel()
        upper[self._velocity_rows] = velocity_bounds.ravel()
        lower[self._acceleration_rows] = -data.acceleration_bounds_m_s2.ravel()
        upper[self._acceleration_rows] = data.acceleration_bounds_m_s2.ravel()
        if self._n_floor:
            lower[self._floor_rows] = data.floor_m - origin[2] if floor_on else -np.inf
        if not self._slots:
            self._solver.update(q=q, l=lower, u=upper)
            return
        normals = data.normals[:, 1:]
        offsets = data.offsets_m[:, 1:] - normals @ origin
        lower[self._obstacle_rows] = np.where(data.active[:, None], offsets, -np.inf).ravel()
        # Switched-off slots keep whatever normals they had: their rows have infinite bounds.
        written = np.where(data.active[:, None, None], normals, self._written_normals)
        if np.array_equal(written, self._written_normals):
            self._solver.update(q=q, l=lower, u=upper)
            return
        self._written_normals = written
        self._ax[self._normal_positions] = written
        self._solver.update(q=q, l=lower, u=upper, Ax=self._ax)

    def _floor_active(self, data: QpData) -> bool:
        """
        Tell whether the floor rows can bind.

        They can when a floor (data.floor_m None: none this step) is within the horizon's reach
        of z_0.
        """
        if not self._n_floor or data.floor_m is None:
            return False
        reach = self.config.ts * float(data.velocity_bounds_m_s[:-1, 2].sum())
        return bool(data.state[2] - reach <= data.floor_m)

    def _shifted(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """Return the previous primal and dual solution moved one step on, the last repeated."""
        if self._previous is None:
            return None
        z, y = self._previous
        z_new = z[self._z_shift]
        last = (self._a_matrix @ z[self._n_states - STATE_DIM:self._n_states]
                + self._b_matrix @ z[self._slack_start - INPUT_DIM:self._slack_start])
        z_new[self._n_states - STATE_DIM:self._n_states] = last
        return z_new, y[self._y_shift]

    def solve(self, data: QpData, warm_start: str = 'shift') -> QpSolution:
        """
        Update the QP with one step's data and solve it.

        Args:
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
            z_guess, y_guess = np.zeros(self._n), np.zeros(self._m)
        else:
            # The previous solution lives in the frame of the previous p_0.
            z_guess, y_guess = guess[0].copy(), guess[1]
            positions = z_guess[:self._n_states].reshape(self._horizon + 1, STATE_DIM)[:, :3]
            positions += self._origin - origin
            z_guess[:3] = 0.0
            z_guess[3:STATE_DIM] = data.state[3:]
        self._origin = origin
        self._solver.warm_start(x=z_guess, y=y_guess)
        result = self._solver.solve(raise_error=False)
        info = result.info
        solved = info.status_val == _SOLVED
        iterations, solver_time = int(info.iter), float(info.solve_time + info.polish_time)
        if solved and info.prim_res > self.config.max_primal_residual_m:
            refined = self._refine(solver_time)
            if refined is not None:
                result = refined
                iterations += int(result.info.iter)
                solver_time += float(result.info.solve_time + result.info.polish_time)
        z = np.asarray(result.x, dtype=np.float64)
        y = np.asarray(result.y, dtype=np.float64)
        finite = z.shape == (self._n,) and bool(np.all(np.isfinite(z)))
        if solved and finite and np.all(np.isfinite(y)):
            self._previous = (z.copy(), y.copy())
        else:
            self._previous = None
        if not finite:
            z = np.full(self._n, np.nan)
        n_x, horizon = self._n_states, self._horizon
        states = z[:n_x].reshape(horizon + 1, STATE_DIM).copy()
        states[:, :3] += origin
        slacks = np.zeros(horizon + 1)
        if self._slots:
            slacks[1:] = self._slack_unit * z[self._slack_start:self._floor_start]
            start_violation = (data.offsets_m[data.active, 0]
                               - data.normals[data.active, 0] @ origin)
            slacks[0] = max(0.0, float(start_violation.max(initial=0.0)))
        floor_slacks = None
        if self._n_floor and data.floor_m is not None:
            floor_slacks = np.zeros(horizon + 1)
            floor_slacks[0] = max(0.0, data.floor_m - origin[2])
            if self._floor_active(data):
                floor_slacks[1:] = self._slack_unit * z[self._floor_start:]
            elif not finite:
                floor_slacks[1:] = np.nan
        return QpSolution(
            states=states,
            inputs=z[n_x:self._slack_start].reshape(horizon, INPUT_DIM).copy(),
            slacks_m=slacks, solved=bool(solved), status=str(info.status),
            iterations=iterations, solver_time_s=solver_time, floor_slacks_m=floor_slacks)

    def _refine(self, spent_s: float) -> Any:
        """
        Continue the solve at ``refine_eps`` from where it stopped: OSQP's result, or None.

        Called when the first solve ended with a primal residual above
        ``max_primal_residual_m`` (its polishing did not find the active set): its ADMM
        iterate is OSQP's starting point, so only the missing iterations are run, within what
        is left of ``time_limit_s``.
        """
        config = self.config
        remaining = config.time_limit_s - spent_s
        if remaining <= 0.0:
            return None
        self._solver.update_settings(eps_abs=config.refine_eps, eps_rel=config.refine_eps,
                                     time_limit=remaining)
        result = self._solver.solve(raise_error=False)
        self._solver.update_settings(eps_abs=config.eps_abs, eps_rel=config.eps_rel,
                                     time_limit=config.time_limit_s)
        return result if result.info.status_val == _SOLVED else None

    def forget(self) -> None:
        """Drop the stored solution, so the next solve starts cold."""
        self._previous = None


def _shift(array: NDArray, axis: int) -> NDArray:
    """``array`` moved one place back along ``axis``, its last entry repeated."""
    if array.size == 0:
        return array.copy()
    shifted = np.roll(array, -1, axis=axis)
    if axis == 0:
        shifted[-1] = array[-1]
    else:
        shifted[:, -1] = array[:, -1]
    return shifted
