"""
DBSCAN with the labels of open3d's ``PointCloud.cluster_dbscan``, single-threaded.

open3d's DBSCAN runs on an OpenMP team, whose calls stall on a machine with fewer free cores
than threads (docs/design/perception.md, "Single-threaded DBSCAN"). Here one
``scipy.spatial.cKDTree`` query of the NEAREST_EDGES nearest points within eps gives the core
points, the edges that seed the clusters (``scipy.sparse.csgraph.connected_components``) and
the border points' neighbours; components are then joined where two of them come within eps
(which the nearest edges may have missed), checked only for components whose boxes, grown by
eps, overlap.

The labels are open3d's, point for point (``test/test_dbscan.py`` compares them):

- a point is a core point when at least ``min_points`` points, itself included, lie within
  ``eps`` of it;
- the core points connected through neighbours that are core points form one cluster;
  clusters are numbered 0, 1, ... in the order of their lowest-index core point (open3d
  starts a cluster at every unvisited core point, in index order, and grows it wholly);
- a point that is not a core point but neighbours one joins the cluster of lowest number
  among its core neighbours (the first to reach it); every other point is noise (-1).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

NOISE_LABEL = -1  # the label of a point in no cluster
NEAREST_EDGES = 12  # [-] nearest neighbours per core point that seed the components


def dbscan_labels(points: ArrayLike, eps: float, min_points: int) -> NDArray[np.int64]:
    """(N,) cluster labels of ``points`` (N, 3), NOISE_LABEL for noise (see the module)."""
    points = np.asarray(points, dtype=np.float64)
    count = points.shape[0]
    labels = np.full(count, NOISE_LABEL, dtype=np.int64)
    need = max(1, int(min_points))
    if count == 0 or need > count:
        return labels
    # One query: the k nearest points within eps (itself first). A point is a core point when
    # its need-th nearest is within eps; a point that is not has all its neighbours within eps
    # in the list (fewer than need <= k), so the border points need no other query.
    k = min(max(need, NEAREST_EDGES), count)
    distances, neighbours = cKDTree(points).query(points, k=list(range(1, k + 1)),
                                                  distance_upper_bound=eps)
    close = np.isfinite(distances)  # (N, k); a missing neighbour has index N
    core = close[:, need - 1]
    core_index = np.flatnonzero(core)
    if core_index.size == 0:
        return labels
    core_of = np.append(core, False)  # core_of[N] (no neighbour) is False
    position = np.full(count + 1, -1, dtype=np.int64)
    position[core_index] = np.arange(core_index.size)
    # The edges from each core point to its nearest core points, row by row: the rows of a
    # CSR graph of the core points, built directly (a COO graph's conversion costs more).
    edges = (close & core_of[neighbours])[core_index]
    row_starts = np.zeros(core_index.size + 1, dtype=np.int64)
    np.cumsum(edges.sum(axis=1), out=row_starts[1:])
    graph = csr_matrix((np.ones(row_starts[-1]), position[neighbours[core_index][edges]],
                        row_starts), shape=(core_index.size, core_index.size))
    components = _core_components(points[core_index], eps, graph)
    # Number the clusters by their lowest-index core point (core_index is ascending).
    found, first_seen = np.unique(components, return_index=True)
    number = np.empty(components.max() + 1, dtype=np.int64)
    number[found[np.argsort(first_seen)]] = np.arange(found.size)
    labels[core_index] = number[components]
    # Border points: the lowest cluster number among their core neighbours.
    others = np.flatnonzero(~core)
    if others.size:
        unreached = np.iinfo(np.int64).max
        near = neighbours[others]
        candidates = np.where(close[others] & core_of[near],
                              np.append(labels, unreached)[near], unreached).min(axis=1)
        reached = candidates != unreached
        labels[others[reached]] = candidates[reached]
    return labels


def _core_components(points: NDArray[np.float64], eps: float, graph: csr_matrix
                     ) -> NDArray[np.int64]:
    """
    Return the (C,) component of each core point.

    Components of the graph of pairs closer than ``eps``, from ``graph`` (C, C), the edges
    between each point and its nearest neighbours.

    Listing every pair is what makes DBSCAN slow on dense returns (hundreds of neighbours per
    point); the components need far fewer edges. The NEAREST_EDGES nearest neighbours within
    eps give components that can only be finer than the true ones; then every component is
    checked against the points outside it near its bounding box (the nearest of them to it
    within eps joins the two), which restores every missing connection.
    """
    found, components = connected_components(graph, directed=False)
    if found == 1:
        return components
    count = points.shape[0]
    parent = np.arange(found)

    def root(node: int) -> int:
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    order = np.argsort(components, kind='stable')
    starts = np.searchsorted(components[order], np.arange(found))
    sorted_points = points[order]
    low = np.minimum.reduceat(sorted_points, starts, axis=0) - eps
    high = np.maximum.reduceat(sorted_points, starts, axis=0) + eps
    # Only components whose boxes, grown by eps, overlap can hold a missing pair.
    overlap = np.all((low[:, None] <= high[None]) & (low[None] <= high[:, None]), axis=2)
    pairs = np.nonzero(np.triu(overlap, 1))
    ends = np.append(starts[1:], count)
    trees: dict[int, cKDTree] = {}  # one tree per component, built when first needed
    for one, other in zip(pairs[0].tolist(), pairs[1].tolist()):
        others = sorted_points[starts[other]:ends[other]]
        others = others[np.all((others >= low[one]) & (others <= high[one]), axis=1)]
        if others.size == 0 or root(one) == root(other):
            continue
        if one not in trees:
            trees[one] = cKDTree(sorted_points[starts[one]:ends[one]])
        gap, _ = trees[one].query(others, distance_upper_bound=eps)
        if np.isfinite(gap).any():
            a, b = root(one), root(other)
            parent[max(a, b)] = min(a, b)
    roots = np.array([root(c) for c in range(found)])
    return roots[components]
