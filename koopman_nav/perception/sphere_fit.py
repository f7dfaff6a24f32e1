"""
Least-squares sphere fit of a partial view (a LiDAR sees only the near side of an obstacle).

The algebraic fit (Kasa) linearises |p - c|^2 = r^2 as 2 p.c + (r^2 - |c|^2) = |p|^2 and is one
least-squares solve; on a cap seen from one side it is biased toward small spheres, so a few
Gauss-Newton steps on the geometric residual |p - c| - r follow. A far obstacle is hit by one or
two beams only: its points lie on an arc, which a whole family of spheres fits, so the fit also
reports its conditioning, and :func:`fit_circle_xy` (the same fit in the horizontal plane, 3
unknowns, exact for a vertical cylinder and for a sphere's horizontal slices) is the fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

GAUSS_NEWTON_STEPS = 5  # [-] refinement steps of the geometric residual
MIN_SPHERE_POINTS = 4  # [-] a sphere has four degrees of freedom
MIN_CIRCLE_POINTS = 3  # [-] a circle has three
MAX_CONDITION = 1e12  # [-] a Gauss-Newton system worse than this is singular (rms reported inf)


@dataclass(frozen=True)
class SphereFit:
    """
    A fitted sphere or circle.

    ``centre`` (3,) or (2,) [m], ``radius`` [m], ``rms_m`` RMS residual [m], ``condition``
    the condition number of the final Gauss-Newton system.
    """

    centre: NDArray[np.float64]
    radius: float
    rms_m: float
    condition: float


def fit_sphere(points: NDArray[np.float64]) -> SphereFit | None:
    """
    Least-squares sphere through ``points`` (K, 3) [m]; None if degenerate (K < 4, planar).

    Returns
    -------
    The geometric least-squares sphere, or None when the system is singular or not finite.

    """
    return _fit(points, MIN_SPHERE_POINTS)


def fit_circle_xy(points: NDArray[np.float64]) -> SphereFit | None:
    """
    Least-squares circle through the horizontal projection of ``points`` (K, 3) [m].

    Returns
    -------
    The fit with a (2,) centre (x, y), or None when degenerate (K < 3, collinear).

    """
    return _fit(np.ascontiguousarray(points[:, :2]), MIN_CIRCLE_POINTS)


def _fit(points: NDArray[np.float64], min_points: int) -> SphereFit | None:
    """Geometric least-squares hypersphere through ``points`` (K, D), D = 2 or 3."""
    if points.shape[0] < min_points:
        return None
    dim = points.shape[1]
    mean = points.mean(axis=0)
    local = points - mean  # conditioning: fit around the cluster mean
    design = np.column_stack([2.0 * local, np.ones(local.shape[0])])
    target = np.einsum('ij,ij->i', local, local)
    solution, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
    if rank < dim + 1:
        return None
    centre = solution[:dim]
    radius_sq = solution[dim] + centre @ centre
    if not np.isfinite(radius_sq) or radius_sq <= 0.0:
        return None
    radius = float(np.sqrt(radius_sq))
    condition = np.inf
    for _ in range(GAUSS_NEWTON_STEPS):
        offsets = local - centre
        distances = np.linalg.norm(offsets, axis=1)
        if np.any(distances == 0.0):
            return None
        jacobian = np.column_stack([-offsets / distances[:, None], -np.ones(local.shape[0])])
        normal = jacobian.T @ jacobian
        condition = float(np.linalg.cond(normal))
        if not np.isfinite(condition) or condition > MAX_CONDITION:
            return SphereFit(centre + mean, radius, np.inf, condition)
        step = np.linalg.solve(normal, jacobian.T @ (radius - distances))
        centre = centre + step[:dim]
        radius = radius + float(step[dim])
    residual = np.linalg.norm(local - centre, axis=1) - radius
    if not np.isfinite(radius) or radius <= 0.0:
        return None
    return SphereFit(centre + mean, radius, float(np.sqrt(np.mean(residual ** 2))), condition)
