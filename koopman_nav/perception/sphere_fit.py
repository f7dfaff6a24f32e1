"""
Least-squares sphere fit of a partial view (a LiDAR sees only the near side of an obstacle).

The algebraic fit (Kasa) linearises |p - c|^2 = r^2 as 2 p.c + (r^2 - |c|^2) = |p|^2 and is one
least-squares solve; on a cap seen from one side it is biased toward small spheres, so a few
Gauss-Newton steps on the geometric residual |p - c| - r follow. A far obstacle is hit by one or
two beams only: its points lie on an arc, which a whole family of spheres fits, so the fit also
reports its conditioning, and :func:`fit_circle_xy` (the same fit in the horizontal plane, 3
unknowns, exact for a vertical cylinder and for a sphere's horizontal slices) is the fallback.

:func:`fit_spheres` and :func:`fit_circles_xy` fit the clusters of a scan together: a
Gauss-Newton step of one cluster is a handful of tiny numpy calls, whose overhead is the cost,
so the steps of all clusters run as one set of array operations, with one conditioning and one
solve call for the stack of their normal equations. The algebraic fit and the products of the
normal equations stay per cluster, so each fit is the one of the cluster fitted alone, to the
bit (``test/test_perception.py`` compares them with the per-cluster code).
"""

from __future__ import annotations

from collections.abc import Sequence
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
    return _fit_all([points], MIN_SPHERE_POINTS)[0]


def fit_circle_xy(points: NDArray[np.float64]) -> SphereFit | None:
    """
    Least-squares circle through the horizontal projection of ``points`` (K, 3) [m].

    Returns
    -------
    The fit with a (2,) centre (x, y), or None when degenerate (K < 3, collinear).

    """
    return fit_circles_xy([points])[0]


def fit_spheres(clusters: Sequence[NDArray[np.float64]]) -> list[SphereFit | None]:
    """Return :func:`fit_sphere` of each of ``clusters`` (each (K, 3) [m]), fitted together."""
    return _fit_all(clusters, MIN_SPHERE_POINTS)


def fit_circles_xy(clusters: Sequence[NDArray[np.float64]]) -> list[SphereFit | None]:
    """Return :func:`fit_circle_xy` of each of ``clusters`` (each (K, 3) [m]), fitted together."""
    return _fit_all([np.ascontiguousarray(points[:, :2]) for points in clusters],
                    MIN_CIRCLE_POINTS)


def _fit_all(clusters: Sequence[NDArray[np.float64]], min_points: int
             ) -> list[SphereFit | None]:
    """
    Return the geometric least-squares hypersphere through each cluster (K, D), D = 2 or 3.

    None for a cluster of fewer than ``min_points`` or whose fit is degenerate; a fit whose
    Gauss-Newton system becomes singular stops there (rms reported inf).
    """
    fits: list[SphereFit | None] = [None] * len(clusters)
    chosen = [index for index, points in enumerate(clusters) if points.shape[0] >= min_points]
    if not chosen:
        return fits
    sizes = np.array([clusters[index].shape[0] for index in chosen])
    bounds = list(zip(np.cumsum(sizes) - sizes, np.cumsum(sizes)))  # each cluster's rows
    owner = np.repeat(np.arange(len(chosen)), sizes)  # the cluster of each row
    means = np.array([clusters[index].mean(axis=0) for index in chosen])
    local = np.concatenate([clusters[index] for index in chosen]) - means[owner]
    count, dim = local.shape  # conditioning: each cluster is fitted around its mean
    design = np.column_stack([2.0 * local, np.ones(count)])
    target = np.einsum('ij,ij->i', local, local)
    centre = np.zeros((len(chosen), dim))
    radius = np.zeros(len(chosen))
    valid = np.ones(len(chosen), dtype=bool)  # not degenerate
    for cluster, (start, stop) in enumerate(bounds):  # the algebraic fit: one solve each
        solution, _, rank, _ = np.linalg.lstsq(design[start:stop], target[start:stop],
                                               rcond=None)
        centre[cluster] = solution[:dim]
        radius_sq = solution[dim] + solution[:dim] @ solution[:dim]
        if rank < dim + 1 or not np.isfinite(radius_sq) or radius_sq <= 0.0:
            valid[cluster] = False
        else:
            radius[cluster] = np.sqrt(radius_sq)
    condition = np.full(len(chosen), np.inf)
    singular = np.zeros(len(chosen), dtype=bool)  # stopped on a singular system
    stepping = valid.copy()
    jacobian = np.empty((count, dim + 1))  # of the geometric residual |p - c| - r
    jacobian[:, dim] = -1.0
    for _ in range(GAUSS_NEWTON_STEPS):
        towards = centre[owner] - local  # from each point to its cluster's centre
        distances = np.linalg.norm(towards, axis=1)
        if (distances == 0.0).any():  # a point on the centre: that fit is degenerate
            on_centre = np.zeros(len(chosen), dtype=bool)
            on_centre[owner[distances == 0.0]] = True
            valid &= ~(stepping & on_centre)
            stepping &= ~on_centre
        active = np.flatnonzero(stepping)
        if active.size == 0:
            break
        with np.errstate(divide='ignore', invalid='ignore'):  # rows of clusters not stepping
            np.divide(towards, distances[:, None], out=jacobian[:, :dim])
        residual = radius[owner] - distances
        # The normal equations per cluster; their conditioning and solves in one call each.
        normals = np.array([jacobian[start:stop].T @ jacobian[start:stop]
                            for start, stop in (bounds[cluster] for cluster in active)])
        gradients = np.array([jacobian[start:stop].T @ residual[start:stop]
                              for start, stop in (bounds[cluster] for cluster in active)])
        condition[active] = np.linalg.cond(normals)
        solvable = np.isfinite(condition[active]) & (condition[active] <= MAX_CONDITION)
        singular[active[~solvable]] = True
        stepping[active[~solvable]] = False
        if solvable.any():
            steps = np.linalg.solve(normals[solvable], gradients[solvable, :, None])[:, :, 0]
            centre[active[solvable]] += steps[:, :dim]
            radius[active[solvable]] += steps[:, dim]
    distances = np.linalg.norm(local - centre[owner], axis=1)
    for cluster, index in enumerate(chosen):
        if not valid[cluster]:
            continue
        if singular[cluster]:
            fits[index] = SphereFit(centre[cluster] + means[cluster], float(radius[cluster]),
                                    np.inf, float(condition[cluster]))
            continue
        if not np.isfinite(radius[cluster]) or radius[cluster] <= 0.0:
            continue
        start, stop = bounds[cluster]
        residual = distances[start:stop] - radius[cluster]
        fits[index] = SphereFit(centre[cluster] + means[cluster], float(radius[cluster]),
                                float(np.sqrt(np.mean(residual ** 2))),
                                float(condition[cluster]))
    return fits
