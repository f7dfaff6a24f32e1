"""
Convex MPC planner of the paper (Sec. IV).

Dodecahedral obstacle half-spaces; DAQP, OSQP or CVXPY backends.

Pure numpy/scipy/daqp/osqp/cvxpy; no ROS. The entry point is :class:`MpcPlanner`::

    planner = MpcPlanner(MpcConfig(horizon_steps=15, backend='daqp'))
    plan = planner.plan(state, goal, [ObstaclePrediction(positions, radius), ...])
    send(plan.command)   # always finite and within +-v_max; plan.fallback says if it is a
                         # fallback and plan.status why
"""

from __future__ import annotations

from koopman_nav.mpc.config import BACKENDS, MpcConfig, POLYTOPES
from koopman_nav.mpc.model import discretize, qp_cost, QpData, QpSolution, velocity_envelope
from koopman_nav.mpc.planner import MpcPlanner, ObstaclePrediction, Plan
from koopman_nav.mpc.polytope import DODECAHEDRON_NORMALS, select_normals

__all__ = ['BACKENDS', 'DODECAHEDRON_NORMALS', 'POLYTOPES', 'MpcConfig', 'MpcPlanner',
           'ObstaclePrediction', 'Plan', 'QpData', 'QpSolution', 'discretize', 'qp_cost',
           'select_normals', 'velocity_envelope']
