"""
Obstacle half-spaces: the regular dodecahedron of the paper and its face selection.

Each predicted obstacle position p_i,mu is enclosed in a regular dodecahedron whose faces lie at
distance d_i = R + R_i + delta_i from p_i,mu (the dodecahedron contains the sphere of radius
d_i). Of its 12 faces the MPC keeps one per obstacle and step, the one with the largest signed
distance from the current UAV position p_0 (paper eqs. polytope2, polytopeMAX)::

    j* = argmax_j eta_j^T (p_0 - p_i,mu) - R_i,

and constrains eta_j*^T (p_mu - p_i,mu) >= d_i (eq. LINEARCONSTRAINT), a half-space that
excludes the whole sphere. The dodecahedron is fixed in the ENU map frame; its face normals
are the 12 vertices of the dual icosahedron, (0, +-1, +-phi) and their cyclic permutations
normalised, phi the golden ratio.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

GOLDEN_RATIO = (1.0 + np.sqrt(5.0)) / 2.0
# Below this UAV-obstacle distance [m] the tangent normal (p_0 - p_i)/||.|| is undefined; the
# dodecahedral face is used instead.
MIN_TANGENT_DISTANCE_M = 1e-9


def _dodecahedron_normals() -> NDArray[np.float64]:
    vectors: list[NDArray[np.float64]] = []
    for first in (1.0, -1.0):
        for second in (GOLDEN_RATIO, -GOLDEN_RATIO):
            base = np.array([0.0, first, second])
            vectors.extend(np.roll(base, shift) for shift in range(3))
    normals = np.array(vectors)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals.setflags(write=False)
    return normals


DODECAHEDRON_NORMALS = _dodecahedron_normals()
"""(12, 3) outward unit face normals of the regular dodecahedron, fixed in the map frame."""


def select_normals(uav_position_m: NDArray[np.float64], obstacle_positions_m: NDArray[np.float64],
                   polytope: str = 'dodecahedron') -> NDArray[np.float64]:
    """
    Return the normal eta_i,mu of the half-space kept for each obstacle and step.

    Args:
    ----
    uav_position_m: (3,) p_0, the current UAV position [m].
    obstacle_positions_m: (..., 3) predicted obstacle centres p_i,mu [m], e.g. (M, H + 1, 3).
    polytope: 'dodecahedron' (the face with the largest signed distance from p_0; R_i does not
        change the argmax) or 'tangent' ((p_0 - p_i,mu) / ||p_0 - p_i,mu||).

    Returns
    -------
    (..., 3) unit normals, pointing from the obstacle towards the UAV's side.

    """
    offsets = np.asarray(uav_position_m, dtype=np.float64) - obstacle_positions_m
    faces = DODECAHEDRON_NORMALS[np.argmax(offsets @ DODECAHEDRON_NORMALS.T, axis=-1)]
    if polytope == 'dodecahedron':
        return faces
    if polytope != 'tangent':
        raise ValueError(f"polytope: expected 'dodecahedron' or 'tangent', got {polytope!r}")
    distance = np.linalg.norm(offsets, axis=-1, keepdims=True)
    near = distance < MIN_TANGENT_DISTANCE_M
    return np.where(near, faces, offsets / np.where(near, 1.0, distance))
