"""
From one LiDAR scan to obstacle spheres in the map frame (paper, Section V, perception_module).

The pipeline: drop non-finite returns and the airframe's own (a sphere or box around the sensor,
sensor frame); rotate and translate into ``map`` with the UAV pose at the scan time; fit the
ground plane by RANSAC (open3d ``segment_plane``) on the points below the sensor, accept it only
if it is nearly level, below the sensor and well supported (so a scene without ground, or with a
slanted floor, still works) and drop the points on or under it; voxel-downsample when many points
remain; cluster with DBSCAN (the labels of open3d ``cluster_dbscan``, computed by
:mod:`koopman_nav.perception.dbscan`); drop small clusters. Each cluster gives
a centre, the centroid of eq. EQ_cluster_c or a least-squares sphere fit, and the radius of
eq. EQ_cluster_r, the largest distance from that centre to the cluster's points.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

from koopman_nav.perception.config import PerceptionConfig
from koopman_nav.perception.dbscan import dbscan_labels
from koopman_nav.perception.sphere_fit import fit_circles_xy, fit_spheres, SphereFit
import numpy as np
from numpy.typing import ArrayLike, NDArray
import open3d as o3d

STAGES = ('transform', 'ransac', 'clustering', 'fit')
RANSAC_SAMPLE_POINTS = 3  # [-] points per RANSAC plane hypothesis
NOISE_LABEL = -1  # DBSCAN label of points in no cluster
FIT_CENTROID, FIT_CIRCLE, FIT_SPHERE = 0, 1, 2  # how a detection's centre was estimated


@dataclass(frozen=True)
class Pose:
    """
    The sensor pose in ``map`` at the scan time.

    ``position`` (3,) [m], ``orientation_xyzw`` (4,) unit quaternion (x, y, z, w) of the
    sensor frame (x forward, y left, z up).
    """

    position: NDArray[np.float64]
    orientation_xyzw: NDArray[np.float64]

    def __post_init__(self) -> None:
        position = np.asarray(self.position, dtype=np.float64)
        orientation = np.asarray(self.orientation_xyzw, dtype=np.float64)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f'Pose.position: expected 3 finite numbers, got {position}')
        if orientation.shape != (4,) or not np.all(np.isfinite(orientation)) or not (
                np.linalg.norm(orientation) > 0.0):
            raise ValueError(f'Pose.orientation_xyzw: expected a non-zero finite quaternion, '
                             f'got {orientation}')
        object.__setattr__(self, 'position', position)
        object.__setattr__(self, 'orientation_xyzw', orientation / np.linalg.norm(orientation))

    def rotation(self) -> NDArray[np.float64]:
        """Return the (3, 3) rotation from the sensor frame to ``map``."""
        x, y, z, w = self.orientation_xyzw
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])


@dataclass(frozen=True)
class DetectionStats:
    """
    What :func:`detect` dropped and how long each stage took.

    ``input_points``, ``nonfinite_points``, ``self_points``, ``ground_points`` (counts);
    ``ground_plane`` (4,) a, b, c, d of the accepted ground a x + b y + c z + d = 0 (unit
    normal, c > 0) or None if no plane was accepted; ``clustered_points`` (after voxels);
    ``small_clusters`` dropped; ``sphere_fallbacks``, clusters whose sphere fit was rejected
    (a circle fit or the centroid was used); ``stage_times_s`` {stage: seconds} for the
    stages in STAGES.
    """

    input_points: int = 0
    nonfinite_points: int = 0
    self_points: int = 0
    ground_points: int = 0
    ground_plane: NDArray[np.float64] | None = None
    clustered_points: int = 0
    small_clusters: int = 0
    sphere_fallbacks: int = 0
    stage_times_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Detections:
    """
    The obstacles of one scan in ``map``.

    ``centres`` (M, 3) [m], ``radii`` (M,) [m], ``point_counts`` (M,) points per cluster,
    ``fit_kinds`` (M,) how each centre was estimated: FIT_SPHERE, FIT_CIRCLE (horizontal
    circle fit, centroid height) or FIT_CENTROID; ``stats`` the diagnostics.
    """

    centres: NDArray[np.float64]
    radii: NDArray[np.float64]
    point_counts: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    fit_kinds: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    stats: DetectionStats = field(default_factory=DetectionStats)

    def __len__(self) -> int:
        return int(self.radii.shape[0])


def empty_detections(stats: DetectionStats | None = None) -> Detections:
    """Return detections with no obstacle."""
    return Detections(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int64),
                      np.zeros(0, np.int64), stats or DetectionStats())


def detect(points_sensor: ArrayLike, pose: Pose, config: PerceptionConfig | None = None
           ) -> Detections:
    """
    Detect the obstacles of one scan.

    Args:
    ----
    points_sensor: (N, 3) returns [m] in the sensor frame; NaN or inf rows are dropped.
    pose: the sensor pose in ``map`` at the scan time.
    config: the pipeline parameters (default: PerceptionConfig()).

    Returns
    -------
    The detections (M obstacles) in ``map``, with the diagnostics.

    Raises
    ------
    ValueError when ``points_sensor`` is not an (N, 3) array of numbers.

    """
    config = config or PerceptionConfig()
    times: dict[str, float] = {}
    start = time.perf_counter()
    try:
        points = np.asarray(points_sensor, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f'points_sensor: expected an (N, 3) array of numbers ({error})'
                         ) from None
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f'points_sensor: expected shape (N, 3), got {points.shape}')
    input_count = points.shape[0]
    finite_xyz = np.isfinite(points)
    # Column by column: numpy's reductions along a length-3 axis are 30 times slower.
    finite = finite_xyz[:, 0] & finite_xyz[:, 1] & finite_xyz[:, 2]
    if not finite.all():  # the nodes hand over finite returns only: no copy then
        points = points.compress(finite, axis=0)
    own = _self_mask(points, config)
    if own.any():
        points = points.compress(~own, axis=0)
    points = points @ pose.rotation().T  # the one transform into map
    for axis in range(3):  # column by column again: a broadcast (3,) add is 3 times slower
        points[:, axis] += pose.position[axis]
    times['transform'] = time.perf_counter() - start

    start = time.perf_counter()
    plane = _ground_plane(points, pose.position, config)
    ground_count = 0
    if plane is not None:
        off_ground = points @ plane[:3] + plane[3] > config.ground_distance_threshold_m
        ground_count = int(points.shape[0] - off_ground.sum())
        points = points.compress(off_ground, axis=0)  # 5 times faster than points[mask]
    times['ransac'] = time.perf_counter() - start

    start = time.perf_counter()
    clusters, small = _clusters(points, config)
    times['clustering'] = time.perf_counter() - start

    start = time.perf_counter()
    centres, kinds = _centres(clusters, pose.position, config)
    radii = [float(np.sqrt(np.max(np.sum((cluster - centre) ** 2, axis=1))))
             for cluster, centre in zip(clusters, centres)]
    fallbacks = (sum(kind != FIT_SPHERE for kind in kinds)
                 if config.centre_estimator == 'sphere_fit' else 0)
    times['fit'] = time.perf_counter() - start

    stats = DetectionStats(input_points=input_count, nonfinite_points=int((~finite).sum()),
                           self_points=int(own.sum()), ground_points=ground_count,
                           ground_plane=plane, clustered_points=int(sum(map(len, clusters))),
                           small_clusters=small, sphere_fallbacks=fallbacks,
                           stage_times_s=times)
    if not clusters:
        return empty_detections(stats)
    return Detections(np.array(centres), np.array(radii),
                      np.array([len(c) for c in clusters], dtype=np.int64),
                      np.array(kinds, dtype=np.int64), stats)


def _self_mask(points: NDArray[np.float64], config: PerceptionConfig) -> NDArray[np.bool_]:
    """(N,) True for the airframe's own returns (sensor frame)."""
    if config.self_filter_shape == 'sphere':
        return np.einsum('ij,ij->i', points, points) <= config.self_filter_radius_m ** 2
    inside = np.abs(points) <= np.asarray(config.self_filter_half_extents_m)
    return inside[:, 0] & inside[:, 1] & inside[:, 2]


def _ground_plane(points: NDArray[np.float64], sensor: NDArray[np.float64],
                  config: PerceptionConfig) -> NDArray[np.float64] | None:
    """
    Return the accepted ground plane (4,) with unit normal pointing up, or None.

    RANSAC runs on the points at least ``ground_min_clearance_m`` below the sensor (an even
    stride of at most ``ground_ransac_max_points`` of them); the plane must be within
    ``ground_max_tilt_deg`` of level, below the sensor and have ``ground_min_inliers``.
    """
    candidates = np.flatnonzero(points[:, 2] <= sensor[2] - config.ground_min_clearance_m)
    if candidates.size < max(config.ground_min_inliers, RANSAC_SAMPLE_POINTS):
        return None
    stride = max(1, math.ceil(candidates.size / config.ground_ransac_max_points))
    sample = points[candidates[::stride]]  # only the sample is copied
    o3d.utility.random.seed(config.ransac_seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(sample))
    model, inliers = cloud.segment_plane(config.ground_distance_threshold_m,
                                         RANSAC_SAMPLE_POINTS, config.ground_ransac_iterations)
    plane = np.asarray(model, dtype=np.float64)
    norm = np.linalg.norm(plane[:3])
    if len(inliers) < config.ground_min_inliers or not np.isfinite(norm) or norm == 0.0:
        return None
    plane = plane / norm
    if plane[2] < 0.0:
        plane = -plane
    if plane[2] < math.cos(math.radians(config.ground_max_tilt_deg)):
        return None
    if sensor @ plane[:3] + plane[3] < config.ground_min_clearance_m:
        return None
    return plane


def _clusters(points: NDArray[np.float64], config: PerceptionConfig
              ) -> tuple[list[NDArray[np.float64]], int]:
    """Return the clusters (each (K, 3)) of at least ``min_cluster_points``, and how many not."""
    if points.shape[0] == 0:
        return [], 0
    if points.shape[0] > config.voxel_max_points:
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        points = np.asarray(cloud.voxel_down_sample(config.voxel_size_m).points)
    # open3d's cluster_dbscan labels, single-threaded (docs/design/perception.md)
    labels = dbscan_labels(points, config.cluster_eps_m, config.cluster_min_neighbours)
    keep = labels != NOISE_LABEL
    labels, points = labels[keep], points.compress(keep, axis=0)
    if labels.size == 0:
        return [], 0
    order = np.argsort(labels, kind='stable')
    counts = np.bincount(labels)
    groups = np.split(points[order], np.cumsum(counts)[:-1])
    big = [group for group in groups if group.shape[0] >= config.min_cluster_points]
    return big, int(sum(1 for group in groups if 0 < group.shape[0] < config.min_cluster_points))


def _centres(clusters: list[NDArray[np.float64]], sensor: NDArray[np.float64],
             config: PerceptionConfig) -> tuple[list[NDArray[np.float64]], list[int]]:
    """
    Return the centre (3,) and the FIT_* kind of each cluster (K, 3).

    The sphere fit is used when it is well conditioned, fits within ``sphere_fit_max_rms_m``,
    is not too large and lies behind the centroid as seen from the sensor (a LiDAR sees the
    near side); else the horizontal circle fit under the same tests, at the centroid's height;
    else the centroid. The clusters' sphere fits are computed together, then the circle fits
    of those that need one.
    """
    centres = [cluster.mean(axis=0) for cluster in clusters]  # the centroids
    kinds = [FIT_CENTROID] * len(clusters)
    if config.centre_estimator == 'centroid':
        return centres, kinds
    fitted = [index for index, cluster in enumerate(clusters)
              if cluster.shape[0] >= config.sphere_fit_min_points]
    for index, sphere in zip(fitted, fit_spheres([clusters[index] for index in fitted])):
        if sphere is not None and _plausible(sphere, centres[index], sensor, config):
            centres[index], kinds[index] = sphere.centre, FIT_SPHERE
    rest = [index for index, kind in enumerate(kinds) if kind != FIT_SPHERE]
    for index, circle in zip(rest, fit_circles_xy([clusters[index] for index in rest])):
        if circle is not None and _plausible(circle, centres[index], sensor, config):
            centres[index] = np.array([circle.centre[0], circle.centre[1], centres[index][2]])
            kinds[index] = FIT_CIRCLE
    return centres, kinds


def _plausible(fit: SphereFit | None, centroid: NDArray[np.float64],
               sensor: NDArray[np.float64], config: PerceptionConfig) -> bool:
    """Tell whether a sphere (3-D centre) or circle (2-D centre) fit passes _centres' tests."""
    if fit is None:
        return False
    dim = fit.centre.shape[0]
    behind = (fit.centre - centroid[:dim]) @ (centroid[:dim] - sensor[:dim]) > 0.0
    return bool(behind and fit.rms_m <= config.sphere_fit_max_rms_m
                and fit.radius <= config.sphere_fit_max_radius_m
                and fit.condition <= config.sphere_fit_max_condition)
