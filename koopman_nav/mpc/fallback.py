"""
The evasive fallback: when the QP gives no plan, fly the escape that keeps the most clearance.

Braking to zero velocity is the safe fallback against still obstacles, but in front of a mover
it waits for the hit. :func:`escape_plan` instead scores a fixed set of candidate plans against
the obstacles' predictions over the horizon and returns the best:

- braking (:func:`koopman_nav.mpc.model.ramped_inputs` toward zero velocity), kept as one
  candidate among others;
- constant velocity references along the 26 directions of the cube's faces, edges and corners
  (per axis scaled to v_max) at the speed fractions :data:`SPEED_FRACTIONS`, and the straight
  line to the reference; each reached within the acceleration bound (the reference ramps by at
  most a_max / K per step beyond the current velocity, as braking does).

A candidate's score is its worst margin over mu = 1..H: the smallest of the Euclidean
clearances |p_mu - c_i,mu| - (R + R_i + delta_i) to every obstacle prediction, and of the
height above the altitude floor when there is one; a score >= 0 is safe. Braking is kept when
it is safe (the conservative choice against still obstacles, as before); otherwise the safe
escape that ends nearest the reference wins (ties: the earlier candidate), and when none is
safe the highest score. The set and its order are fixed, so the choice is deterministic.

The QP's obstacle constraints are soft: when they cannot all be met, the QP returns a plan that
enters the safety distance (``Plan.max_violation_m`` > 0). :func:`better_escape` then scores
that plan like the candidates, and the planner flies the best escape instead when the QP's plan
is predicted to enter an obstacle's safety distance and the escape keeps at least
:data:`ESCAPE_GAIN_M` more margin (a plan that only infringes the linearised half-spaces or
only presses against the altitude floor, or an escape that is barely better, keeps the QP's
plan).
"""

from __future__ import annotations

from collections.abc import Sequence
import itertools
from typing import TYPE_CHECKING

from koopman_nav.mpc.config import MpcConfig
from koopman_nav.mpc.model import POSITION, ramped_inputs
import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # planner.py imports this module
    from koopman_nav.mpc.planner import ObstaclePrediction

SPEED_FRACTIONS = (1.0, 0.5)  # [-] of v_max, the escape speeds tried
# [m] margin an escape must gain over an infeasible QP plan to replace it: small against the
# 0.3 m safety margin; keeps the planner from switching between two plans nearly as good.
ESCAPE_GAIN_M = 0.05
ENTRY_TOLERANCE_M = 1e-3  # [m] a QP plan entering a safety distance by less is rounding
BRAKING = 'braking'
EVASION = 'evasion'


def _directions() -> NDArray[np.float64]:
    """Return the 26 unit directions to the faces, edges and corners of a cube, fixed order."""
    cells = [np.array(c, dtype=float) for c in itertools.product((-1, 0, 1), repeat=3)
             if any(c)]
    return np.array([c / np.linalg.norm(c) for c in cells])


DIRECTIONS = _directions()


def worst_margin(states: NDArray[np.float64], centres: NDArray[np.float64],
                 distances: NDArray[np.float64], floor_m: float | None) -> float:
    """
    Return the smallest margin [m] over mu = 1..H of ``states``.

    The margins are |p_mu - c_i,mu| - d_i for the obstacles ``centres`` (M, H + 1, 3) with
    required distances ``distances`` (M,), and z_mu - ``floor_m`` (None: no floor); +inf
    with neither.
    """
    positions = states[1:, POSITION]
    worst = np.inf
    if centres.shape[0]:
        gaps = np.linalg.norm(centres[:, 1:, :] - positions[None, :, :], axis=2)
        worst = float((gaps - distances[:, None]).min())
    if floor_m is not None:
        worst = min(worst, float((positions[:, 2] - floor_m).min()))
    return worst


def escape_plan(a_matrix: NDArray[np.float64], b_matrix: NDArray[np.float64],
                state: NDArray[np.float64], reference: NDArray[np.float64],
                centres: NDArray[np.float64], distances: NDArray[np.float64],
                config: MpcConfig, floor_m: float | None = None
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], str, float]:
    """
    Return the best candidate plan (see the module docstring).

    Args:
    ----
    a_matrix, b_matrix: the planner's discrete model.
    state: (6,) measured state [p, v]; reference: (3,) the (clipped) goal [m].
    centres: (M, H + 1, 3) the obstacles' predicted centres [m]; distances: (M,) R + R_i +
        delta_i [m]; floor_m: the altitude floor z_min [m] or None.
    config: the planner's configuration.

    Returns
    -------
    inputs (H, 3), states (H + 1, 6), the action ('braking' or 'evasion') and its score [m].

    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, config.horizon_steps + 1, 3)
    distances = np.asarray(distances, dtype=np.float64).reshape(-1)
    v_max = np.asarray(config.max_velocity_m_s)
    to_goal = reference - state[POSITION]
    norm = float(np.linalg.norm(to_goal))
    directions = [to_goal / norm] if norm > 0.0 else []
    directions += list(DIRECTIONS)
    # Braking (a ramp toward zero velocity) first, then every escape, all rolled out at once.
    targets = [np.zeros(3)] + [
        fraction * float(np.min(v_max / np.maximum(np.abs(direction), 1e-12))) * direction
        for fraction in SPEED_FRACTIONS for direction in directions]
    all_inputs, all_states = ramped_inputs(a_matrix, b_matrix, state, np.array(targets), config)
    best = None
    for index in range(all_inputs.shape[0]):
        action = BRAKING if index == 0 else EVASION
        inputs, states = all_inputs[index], all_states[index]
        score = worst_margin(states, centres, distances, floor_m)
        if action == BRAKING and score >= 0.0:
            return inputs, states, action, score
        safe = score >= 0.0
        progress = -float(np.linalg.norm(states[-1, POSITION] - reference))
        key = (safe, progress if safe else score)
        if best is None or key > best[0]:
            best = (key, action, inputs, states, score)
    assert best is not None  # braking is always a candidate
    _, action, inputs, states, score = best
    return inputs, states, action, score


def better_escape(a_matrix: NDArray[np.float64], b_matrix: NDArray[np.float64],
                  state: NDArray[np.float64], reference: NDArray[np.float64],
                  centres: NDArray[np.float64], distances: NDArray[np.float64],
                  config: MpcConfig, floor_m: float | None, qp_states: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], float, float] | None:
    """
    Return the escape to fly instead of an infeasible QP plan, or None to keep the QP's.

    The QP plan's states are ``qp_states`` (H + 1, 6). The result is (inputs, states,
    escape score, QP score) when the QP plan's obstacle margin is below
    -:data:`ENTRY_TOLERANCE_M` and the best escape's worst margin is at least
    :data:`ESCAPE_GAIN_M` higher than the plan's.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, config.horizon_steps + 1, 3)
    distances = np.asarray(distances, dtype=np.float64).reshape(-1)
    if worst_margin(qp_states, centres, distances, None) >= -ENTRY_TOLERANCE_M:
        return None  # the plan keeps out of every safety distance (the floor alone: kept)
    qp_score = worst_margin(qp_states, centres, distances, floor_m)
    inputs, states, _, score = escape_plan(a_matrix, b_matrix, state, reference, centres,
                                           distances, config, floor_m)
    if score < qp_score + ESCAPE_GAIN_M:
        return None
    return inputs, states, score, qp_score


def prediction_arrays(obstacles: Sequence[ObstaclePrediction], config: MpcConfig
                      ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """
    Return the centres and required distances of the planner's obstacle predictions.

    (M, H + 1, 3) centres and (M,) required distances R + R_i + delta_i of a list of
    :class:`~koopman_nav.mpc.planner.ObstaclePrediction`.
    """
    if not obstacles:
        return np.zeros((0, config.horizon_steps + 1, 3)), np.zeros(0)
    centres = np.stack([o.positions for o in obstacles])
    distances = np.array([config.uav_radius_m + o.radius + (
        config.safety_margin_m if o.safety_margin_m is None else o.safety_margin_m)
        for o in obstacles])
    return centres, distances
