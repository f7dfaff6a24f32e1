"""
The MPC planner: validated inputs in, a plan with a safe command out, every Ts.

:class:`MpcPlanner` builds its backend once (DAQP, OSQP or CVXPY, see :class:`MpcConfig`), then
each call of :meth:`MpcPlanner.plan` propagates the measured state over ``MpcConfig.lead_s``
(the command latency and the actuator lag's equivalent delay) with the command in force,
selects the obstacle half-spaces at the plan's times, fills the QP data and solves.
When the solver does not return a solved, finite solution within its budget, the plan falls
back to the previous plan shifted one step (if it is still feasible for the current
constraints), else to the evasive escape of :mod:`koopman_nav.mpc.fallback` (braking to zero
velocity within the acceleration bound when nothing keeps more clearance); a solved plan that
enters the safety distance (the soft constraints gave way) is replaced by that escape when the
escape keeps clearly more margin (:func:`koopman_nav.mpc.fallback.better_escape`); ``fallback`` is
then True and ``status`` says why. The command is always finite and within +-v_max.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
import time
from typing import TypedDict

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.cvxpy_backend import CvxpyBackend
from koopman_nav.mpc.daqp_backend import DaqpBackend
from koopman_nav.mpc.fallback import better_escape, escape_plan, prediction_arrays
from koopman_nav.mpc.model import (discretize, floor_violations, POSITION, qp_cost, QpData,
                                   rollout, STATE_DIM, VELOCITY, velocity_envelope)
from koopman_nav.mpc.osqp_backend import OsqpBackend
from koopman_nav.mpc.polytope import select_normals
from koopman_nav.validation import non_negative
import numpy as np
from numpy.typing import ArrayLike, NDArray

SOLVED = 'solved'
# Slack [m, m/s, m/s^2] allowed when a shifted previous plan is checked against the current
# bounds and half-spaces: rounding, far below any physical effect.
FEASIBILITY_TOLERANCE = 1e-6
Backend = DaqpBackend | OsqpBackend | CvxpyBackend
_BACKEND_CLASSES: dict[str, type[Backend]] = {'daqp': DaqpBackend, 'osqp': OsqpBackend,
                                              'cvxpy': CvxpyBackend}


class _HalfSpaces(TypedDict):
    """The :class:`Plan` fields of the half-spaces a step's QP kept."""

    half_space_normals: NDArray[np.float64]
    half_space_offsets_m: NDArray[np.float64]
    half_space_obstacles: NDArray[np.int64]
    half_space_points_m: NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ObstaclePrediction:
    """
    One obstacle's predicted centres over the horizon and its radius.

    Attributes
    ----------
    positions: (H + 1, 3) p_i,mu for mu = 0..H in the ENU map frame [m].
    radius: R_i, the radius of a sphere enclosing the obstacle [m], >= 0.
    safety_margin_m: delta_i [m], >= 0; None uses ``MpcConfig.safety_margin_m``.
    uncertainty_m: (H + 1,) extra distance per step [m], >= 0 (the prediction's calibrated
        error at that step), or None for none: the distance kept at step mu is then
        R + R_i + delta_i + uncertainty_m[mu].

    """

    positions: NDArray[np.float64]
    radius: float
    safety_margin_m: float | None = None
    uncertainty_m: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        try:
            positions = np.array(self.positions, dtype=np.float64)
        except (TypeError, ValueError) as error:
            raise ValueError(f'positions: expected an (H + 1, 3) array of numbers, got '
                             f'{type(self.positions).__name__} ({error})') from None
        if positions.ndim != 2 or positions.shape[1] != 3 or positions.shape[0] < 2:
            raise ValueError(f'positions: expected shape (H + 1, 3), got {positions.shape}')
        if not np.all(np.isfinite(positions)):
            raise ValueError('positions: expected finite values, got NaN or inf')
        positions.setflags(write=False)
        object.__setattr__(self, 'positions', positions)
        if self.uncertainty_m is not None:
            extra = np.array(self.uncertainty_m, dtype=np.float64)
            if extra.shape != (positions.shape[0],) or not np.all(np.isfinite(extra)) or (
                    np.any(extra < 0.0)):
                raise ValueError(f'uncertainty_m: expected {positions.shape[0]} finite numbers '
                                 f'>= 0, got shape {extra.shape}')
            extra.setflags(write=False)
            object.__setattr__(self, 'uncertainty_m', extra)
        object.__setattr__(self, 'radius', non_negative(self.radius, 'radius'))
        if self.safety_margin_m is not None:
            object.__setattr__(self, 'safety_margin_m',
                               non_negative(self.safety_margin_m, 'safety_margin_m'))


@dataclass(frozen=True, eq=False)
class Plan:
    """
    The result of one :meth:`MpcPlanner.plan` call.

    Attributes
    ----------
    command: (3,) velocity reference to send now, u_0 [m/s], finite and within +-v_max.
    states: (H + 1, 6) planned states [p, v] [m, m/s], states[0] the measured state.
    inputs: (H, 3) planned velocity references [m/s].
    status: 'solved', or 'fallback: <reason>; <what was done>'.
    solve_time_s: wall time of the QP update and solve [s].
    max_violation_m: largest violation of an obstacle half-space or of the altitude floor over
        the plan, mu = 0..H [m] (mu = 0 is the measured state: a start inside a margin or below
        the floor counts); 0 when every obstacle constraint and the floor hold.
    fallback: True when the command does not come from this step's QP.
    cost: the QP objective of the plan (NaN for a fallback).
    iterations: solver iterations.
    solver_time_s: the solver's own solve time [s].
    solver_status: the solver's raw status text.
    reference: (3,) the goal after clipping to ``max_reference_distance_m`` [m].
    obstacles_dropped: obstacles beyond M_max left out (the farthest ones).
    lead_s: how far ahead of the measurement the plan starts [s] (``MpcConfig.lead_s``):
        states[mu] is the state planned for the measurement's time + lead_s + mu Ts, and
        states[0] the measured state propagated over lead_s with the previous command.
    half_space_normals: (K, H + 1, 3) eta_i,mu of the half-spaces kept, K the obstacles in the
        QP (unit, in the map frame).
    half_space_offsets_m: (K, H + 1) their right-hand sides: the plan keeps
        eta_i,mu^T p_mu >= offset_i,mu (up to the slack) [m].
    half_space_obstacles: (K,) the index of each kept obstacle in the ``obstacles`` given.
    half_space_points_m: (K, H + 1, 3) the point of each plane facing its obstacle, the
        centre the QP used moved by the kept distance along the normal [m] (what a display
        draws).

    """

    command: NDArray[np.float64]
    states: NDArray[np.float64]
    inputs: NDArray[np.float64]
    status: str
    solve_time_s: float
    max_violation_m: float
    fallback: bool
    cost: float
    iterations: int
    solver_time_s: float
    solver_status: str
    reference: NDArray[np.float64]
    obstacles_dropped: int = 0
    lead_s: float = 0.0
    half_space_normals: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0, 3)))
    half_space_offsets_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))
    half_space_obstacles: NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64))
    half_space_points_m: NDArray[np.float64] = field(
        default_factory=lambda: np.zeros((0, 0, 3)))


class MpcPlanner:
    """
    Convex MPC of the paper (Sec. IV).

    Soft obstacle half-spaces, a soft altitude floor, and a safe fallback.

    Args:
    ----
    config: planner parameters; None uses the defaults.

    """

    def __init__(self, config: MpcConfig | None = None) -> None:
        self.config = config if config is not None else MpcConfig()
        gain = np.asarray(self.config.model_gain_per_s)
        self.a_matrix, self.b_matrix = discretize(gain, self.config.ts)
        # x(t + lead) = A_lead x(t) + B_lead u_previous: the delay compensation.
        self._lead_a, self._lead_b = discretize(gain, self.config.lead_s)
        self._last_command: NDArray[np.float64] | None = None
        self.backend: Backend = _BACKEND_CLASSES[self.config.backend](self.config)
        self._last_plan: Plan | None = None
        self._shifts = 0

    def reset(self) -> None:
        """Forget the previous plan and warm start (e.g. after a pause or a mode change)."""
        self._last_plan = None
        self._shifts = 0
        self._last_command = None
        self.backend.forget()

    def qp_data(self, state: ArrayLike, goal: ArrayLike,
                obstacles: Sequence[ObstaclePrediction], lead_s: float = 0.0
                ) -> tuple[QpData, int]:
        """
        Validate the arguments and build the QP data of one step (see :meth:`plan`).

        Args:
        ----
        state: (6,) x_0, the state the plan starts from.
        goal, obstacles: as for :meth:`plan`.
        lead_s: how far x_0 lies ahead of the obstacles' mu = 0 [s]; their centres are
            interpolated (extrapolated past mu = H along the last step) to mu + lead_s / Ts.

        Returns
        -------
        The QP data and the number of obstacles dropped beyond M_max.

        """
        data, dropped, _ = self._qp_data(state, goal, obstacles, lead_s)
        return data, dropped

    def _qp_data(self, state: ArrayLike, goal: ArrayLike,
                 obstacles: Sequence[ObstaclePrediction], lead_s: float
                 ) -> tuple[QpData, int, _HalfSpaces]:
        """:meth:`qp_data`, and the kept half-spaces as :class:`Plan` fields."""
        config = self.config
        state = _vector(state, STATE_DIM, 'state')
        goal = _vector(goal, 3, 'goal')
        obstacles = _obstacles(obstacles, config.horizon_steps)
        position = state[POSITION]
        offset = goal - position
        distance = float(np.linalg.norm(offset))
        reference = goal.copy()
        if distance > config.max_reference_distance_m:
            reference = position + offset * (config.max_reference_distance_m / distance)
        dropped = max(0, len(obstacles) - config.max_obstacles)
        keep = np.arange(len(obstacles))
        if dropped:
            clearance = [np.linalg.norm(o.positions[0] - position) - o.radius for o in obstacles]
            keep = np.sort(np.argsort(clearance, kind='stable')[:config.max_obstacles])
            obstacles = [obstacles[index] for index in keep]
        slots, horizon = config.max_obstacles, config.horizon_steps
        normals = np.zeros((slots, horizon + 1, 3))
        offsets = np.zeros((slots, horizon + 1))
        active = np.zeros(slots, dtype=bool)
        points = np.zeros((len(obstacles), horizon + 1, 3))
        if obstacles:
            centres = _interpolated(np.stack([o.positions for o in obstacles]),
                                    lead_s / config.ts)
            distances = np.array([
                config.uav_radius_m + o.radius
                + (config.safety_margin_m if o.safety_margin_m is None else o.safety_margin_m)
                for o in obstacles])
            count = len(obstacles)
            per_step = np.stack([np.zeros(horizon + 1) if o.uncertainty_m is None
                                 else o.uncertainty_m for o in obstacles])
            normals[:count] = select_normals(position, centres, config.polytope)
            kept_distances = distances[:, None] + per_step  # (K, H + 1) [m]
            offsets[:count] = (kept_distances
                               + np.einsum('ijk,ijk->ij', normals[:count], centres))
            points = centres + normals[:count] * kept_distances[:, :, None]
            active[:count] = True
        velocity_bounds, acceleration_bounds = velocity_envelope(state[VELOCITY], config)
        data = QpData(state=state, reference=reference, normals=normals, offsets_m=offsets,
                      active=active, velocity_bounds_m_s=velocity_bounds,
                      acceleration_bounds_m_s2=acceleration_bounds,
                      floor_m=config.min_altitude_m if config.altitude_floor else None)
        half_spaces = _HalfSpaces(half_space_normals=normals[active],
                                  half_space_offsets_m=offsets[active],
                                  half_space_obstacles=keep, half_space_points_m=points)
        return data, dropped, half_spaces

    def plan(self, state: ArrayLike, goal: ArrayLike,
             obstacles: Sequence[ObstaclePrediction] = (),
             previous_command: ArrayLike | None = None) -> Plan:
        """
        Plan one step.

        Args:
        ----
        state: (6,) measured UAV state [p (m), v (m/s)] in the ENU map frame.
        goal: (3,) goal position r [m].
        obstacles: the obstacles' predictions, each with positions (H + 1, 3) over the same
            horizon and sampling period as the planner, mu = 0 at the measurement's time;
            more than M_max keeps the nearest.
        previous_command: (3,) the velocity reference in force until this plan's command
            takes effect [m/s], for the delay compensation (``MpcConfig.lead_s``); None uses
            the command of the previous plan, or, after :meth:`reset` or on the first call,
            the measured velocity (a vehicle in steady flight).

        Returns
        -------
        The plan; see :class:`Plan`.

        Raises
        ------
        ValueError: a wrong shape, a non-finite state, goal or obstacle position, a negative
            radius or margin; the message names the argument.

        """
        start_state = self.lead_state(state, previous_command)
        lead = self.config.lead_s
        data, dropped, half_spaces = self._qp_data(start_state, goal, obstacles, lead)
        start = time.perf_counter()
        solution = self.backend.solve(data, 'shift' if self.config.warm_start else 'cold')
        solve_time = time.perf_counter() - start
        finite = bool(np.all(np.isfinite(solution.states))
                      and np.all(np.isfinite(solution.inputs)))
        if solution.solved and finite:
            v_max = np.asarray(self.config.max_velocity_m_s)
            plan = Plan(
                command=np.clip(solution.inputs[0], -v_max, v_max),
                states=solution.states, inputs=solution.inputs, status=SOLVED,
                solve_time_s=solve_time,
                max_violation_m=_max_violation(data, solution.states),
                fallback=False,
                cost=qp_cost(self.config, data, solution.states, solution.inputs,
                             solution.slacks_m, solution.floor_slacks_m),
                iterations=solution.iterations, solver_time_s=solution.solver_time_s,
                solver_status=solution.status, reference=data.reference,
                obstacles_dropped=dropped, lead_s=lead, **half_spaces)
            if plan.max_violation_m > FEASIBILITY_TOLERANCE:  # the soft constraints gave way
                centres, distances = prediction_arrays(obstacles, self.config)
                escape = better_escape(self.a_matrix, self.b_matrix, data.state,
                                       data.reference, centres, distances, self.config,
                                       data.floor_m, plan.states)
                if escape is not None:
                    self._last_plan, self._shifts = None, 0
                    plan = self._fallback_plan(
                        data, escape[1], escape[0], f'infeasible QP (worst margin '
                        f'{escape[3]:.3f} m)', 'evasion', solution.iterations,
                        solution.solver_time_s, solution.status, solve_time, dropped)
                    plan = replace(plan, lead_s=lead, **half_spaces)
                    self._last_command = plan.command
                    return plan
            self._last_plan, self._shifts = plan, 0
            self._last_command = plan.command
            return plan
        reason = (f'solver status {solution.status!r}' if not solution.solved
                  else 'non-finite solution')
        plan = self._fallback(data, reason, solution.iterations, solution.solver_time_s,
                              solution.status, solve_time, dropped, obstacles)
        plan = replace(plan, lead_s=lead, **half_spaces)
        self._last_command = plan.command
        return plan

    def lead_state(self, state: ArrayLike, previous_command: ArrayLike | None = None
                   ) -> NDArray[np.float64]:
        """
        Return the state a plan starts from.

        The measured state propagated over ``MpcConfig.lead_s`` under the command in force
        (see :meth:`plan`); the state itself without latency.
        """
        state = _vector(state, STATE_DIM, 'state')
        if self.config.lead_s == 0.0:
            return state
        if previous_command is not None:
            command = _vector(previous_command, 3, 'previous_command')
        elif self._last_command is not None:
            command = self._last_command
        else:
            command = state[VELOCITY]
        return self._lead_a @ state + self._lead_b @ command

    def _fallback(self, data: QpData, reason: str, iterations: int, solver_time_s: float,
                  solver_status: str, solve_time_s: float, dropped: int,
                  obstacles: Sequence[ObstaclePrediction] = ()) -> Plan:
        """
        Return the fallback plan.

        The previous plan shifted one step if it is still feasible, else the escape that keeps
        the most clearance from ``obstacles`` (koopman_nav.mpc.fallback; braking is one of its
        candidates).
        """
        horizon = self.config.horizon_steps
        previous = self._last_plan
        if previous is not None and self._shifts < horizon - 1:
            inputs = np.vstack([previous.inputs[1:], previous.inputs[-1:]])
            states = rollout(self.a_matrix, self.b_matrix, data.state, inputs)
            if self._feasible(data, states, inputs):
                action = 'previous plan shifted'
                self._shifts += 1
                plan = self._fallback_plan(data, states, inputs, reason, action, iterations,
                                           solver_time_s, solver_status, solve_time_s,
                                           dropped)
                self._last_plan = plan
                return plan
        centres, distances = prediction_arrays(obstacles, self.config)
        inputs, states, action, _ = escape_plan(self.a_matrix, self.b_matrix, data.state,
                                                data.reference, centres, distances,
                                                self.config, data.floor_m)
        self._last_plan, self._shifts = None, 0
        return self._fallback_plan(data, states, inputs, reason, action, iterations,
                                   solver_time_s, solver_status, solve_time_s, dropped)

    def _fallback_plan(self, data: QpData, states: NDArray[np.float64],
                       inputs: NDArray[np.float64], reason: str, action: str, iterations: int,
                       solver_time_s: float, solver_status: str, solve_time_s: float,
                       dropped: int) -> Plan:
        v_max = np.asarray(self.config.max_velocity_m_s)
        return Plan(command=np.clip(inputs[0], -v_max, v_max), states=states, inputs=inputs,
                    status=f'fallback: {reason}; {action}', solve_time_s=solve_time_s,
                    max_violation_m=_max_violation(data, states), fallback=True,
                    cost=float('nan'), iterations=iterations, solver_time_s=solver_time_s,
                    solver_status=solver_status, reference=data.reference,
                    obstacles_dropped=dropped)

    def _feasible(self, data: QpData, states: NDArray[np.float64],
                  inputs: NDArray[np.float64]) -> bool:
        """Tell whether ``states``/``inputs`` meet the step's hard bounds, half-spaces, floor."""
        tolerance = FEASIBILITY_TOLERANCE
        gain = np.asarray(self.config.velocity_gain_per_s)
        velocity = states[:, VELOCITY]
        return bool(
            np.all(np.abs(inputs) <= np.asarray(self.config.max_velocity_m_s) + tolerance)
            and np.all(np.abs(velocity[1:]) <= data.velocity_bounds_m_s[1:] + tolerance)
            and np.all(np.abs(gain * (inputs - velocity[:-1]))
                       <= data.acceleration_bounds_m_s2 + tolerance)
            and _max_violation(data, states) <= tolerance)


def _max_violation(data: QpData, states: NDArray[np.float64]) -> float:
    """
    Return the largest constraint violation [m], or 0.

    The largest of d_i + eta^T p_i,mu - eta^T p_mu over the active obstacle rows and
    z_min - z_mu over the steps.
    """
    floor = float(floor_violations(data, states).max())
    if not data.active.any():
        return floor
    normals = data.normals[data.active]
    margins = np.einsum('ijk,jk->ij', normals, states[:, POSITION]) - data.offsets_m[data.active]
    return float(max(0.0, -margins.min(), floor))


def _interpolated(centres: NDArray[np.float64], steps: float) -> NDArray[np.float64]:
    """
    Return the (M, H + 1, 3) centres at mu + ``steps`` (steps >= 0).

    Linear between the samples, along the last step past mu = H.
    """
    if steps == 0.0:
        return centres
    if steps <= 1.0:
        following = np.concatenate([centres[:, 1:], 2.0 * centres[:, -1:] - centres[:, -2:-1]],
                                   axis=1)
        return centres + steps * (following - centres)
    # A lead beyond Ts (a short Ts with the lag's delay): shift whole steps, then interpolate.
    whole = int(np.floor(steps))
    last_step = centres[:, -1:] - centres[:, -2:-1]
    extra = centres[:, -1:] + np.arange(1, whole + 2)[None, :, None] * last_step
    extended = np.concatenate([centres, extra], axis=1)
    horizon = centres.shape[1]
    shifted = extended[:, whole:whole + horizon]
    following = extended[:, whole + 1:whole + 1 + horizon]
    return shifted + (steps - whole) * (following - shifted)


def _vector(value: ArrayLike, size: int, name: str) -> NDArray[np.float64]:
    try:
        array = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f'{name}: expected {size} numbers, got {type(value).__name__} '
                         f'({error})') from None
    if array.shape != (size,):
        raise ValueError(f'{name}: expected shape ({size},), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name}: expected finite values, got {array.tolist()}')
    return array


def _obstacles(obstacles: Sequence[ObstaclePrediction], horizon: int
               ) -> list[ObstaclePrediction]:
    if isinstance(obstacles, (str, bytes)) or not isinstance(obstacles, Sequence):
        raise ValueError(f'obstacles: expected a sequence of ObstaclePrediction, got '
                         f'{type(obstacles).__name__}')
    checked = []
    for index, obstacle in enumerate(obstacles):
        if not isinstance(obstacle, ObstaclePrediction):
            raise ValueError(f'obstacles[{index}]: expected an ObstaclePrediction, got '
                             f'{type(obstacle).__name__}')
        if obstacle.positions.shape != (horizon + 1, 3):
            raise ValueError(f'obstacles[{index}].positions: expected shape ({horizon + 1}, 3) '
                             f'(H + 1 = {horizon + 1}), got {obstacle.positions.shape}')
        checked.append(obstacle)
    return checked
