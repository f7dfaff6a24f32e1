"""
Parameters of the perception pipeline: one frozen, validated dataclass (no rclpy).

The defaults were chosen with ``python -m koopman_nav.bench.perception`` on the simulator's
scans (16 channels, 0.01 m range noise): docs/design/perception.md.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

from koopman_nav.parameters import config_options
from koopman_nav.validation import axes, integer, non_negative, one_of, positive

CENTRE_ESTIMATORS = ('sphere_fit', 'centroid')
SELF_FILTER_SHAPES = ('sphere', 'box')


@dataclass(frozen=True)
class PerceptionConfig:
    """
    Parameters of :func:`koopman_nav.perception.detect`.

    Attributes
    ----------
    self_filter_shape: 'sphere' or 'box', the region around the sensor whose returns are the
        airframe's own (sensor frame, centred on the sensor).
    self_filter_radius_m: radius [m] of the 'sphere' self filter (the simulator's airframe
        returns lie 0.25 m out and up to 0.08 m below the sensor).
    self_filter_half_extents_m: half sizes (x, y, z) [m] of the 'box' self filter.
    ground_distance_threshold_m: RANSAC inlier distance [m] to the ground plane; points closer
        than this to the accepted plane, or below it, are dropped.
    ground_ransac_iterations: RANSAC iterations of open3d ``segment_plane``.
    ground_ransac_max_points: the plane is fitted on at most this many points (an even stride
        through the cloud), then applied to every point.
    ground_max_tilt_deg: largest angle [deg] between the plane normal and the vertical for the
        plane to be ground; a steeper plane (a wall) is kept as obstacle points.
    ground_min_inliers: fewest inliers in the fitting subsample for a plane to be ground; with
        fewer (no ground in view) nothing is dropped as ground.
    ground_min_clearance_m: the ground must lie at least this far [m] below the sensor.
    ransac_seed: seed of open3d's random generator, so detection is reproducible.
    voxel_size_m: voxel edge [m] of the downsampling applied before clustering.
    voxel_max_points: downsample only when more points than this remain after the ground.
    cluster_eps_m: DBSCAN neighbourhood radius [m] (open3d ``cluster_dbscan``). It must span
        the gap between two LiDAR rings on an obstacle (2 degrees apart with 16 channels over
        30 degrees: 0.35 m at 10 m), or far obstacles split into one cluster per ring
        (docs/design/perception.md, "Cluster radius").
    cluster_min_neighbours: DBSCAN core-point neighbour count.
    min_cluster_points: clusters with fewer points are dropped.
    centre_estimator: 'sphere_fit' (least-squares sphere, the measured better one) or
        'centroid' (the paper's eq. EQ_cluster_c).
    sphere_fit_min_points: clusters with fewer points skip the sphere fit (circle fit next).
    sphere_fit_max_rms_m: a fit whose RMS residual [m] is larger (not a sphere, e.g. a
        cylinder) falls back to the centroid.
    sphere_fit_max_radius_m: a fitted radius [m] larger than this falls back to the centroid.
    sphere_fit_max_condition: a fit whose Gauss-Newton system is worse conditioned (the points
        lie on an arc of one or two beams) falls back to the horizontal circle fit.

    """

    self_filter_shape: str = 'sphere'
    self_filter_radius_m: float = 0.5
    self_filter_half_extents_m: tuple[float, ...] = (0.4, 0.4, 0.2)
    ground_distance_threshold_m: float = 0.1
    ground_ransac_iterations: int = 50
    ground_ransac_max_points: int = 2000
    ground_max_tilt_deg: float = 30.0
    ground_min_inliers: int = 50
    ground_min_clearance_m: float = 0.2
    ransac_seed: int = 0
    voxel_size_m: float = 0.1
    voxel_max_points: int = 1000
    cluster_eps_m: float = 0.7
    cluster_min_neighbours: int = 3
    min_cluster_points: int = 5
    centre_estimator: str = 'sphere_fit'
    sphere_fit_min_points: int = 8
    sphere_fit_max_rms_m: float = 0.05
    sphere_fit_max_radius_m: float = 3.0
    sphere_fit_max_condition: float = 1.0e4

    def __post_init__(self) -> None:
        one_of(self.self_filter_shape, 'self_filter_shape', SELF_FILTER_SHAPES)
        one_of(self.centre_estimator, 'centre_estimator', CENTRE_ESTIMATORS)
        object.__setattr__(self, 'self_filter_half_extents_m',
                           axes(self.self_filter_half_extents_m, 'self_filter_half_extents_m',
                                non_negative))
        for name in ('self_filter_radius_m', 'ground_min_clearance_m'):
            object.__setattr__(self, name, non_negative(getattr(self, name), name))
        for name in ('ground_distance_threshold_m', 'voxel_size_m', 'cluster_eps_m',
                     'sphere_fit_max_rms_m', 'sphere_fit_max_radius_m',
                     'sphere_fit_max_condition'):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        for name in ('ground_ransac_iterations', 'ground_ransac_max_points',
                     'ground_min_inliers', 'voxel_max_points', 'cluster_min_neighbours',
                     'min_cluster_points', 'sphere_fit_min_points'):
            object.__setattr__(self, name, integer(getattr(self, name), name, 1))
        object.__setattr__(self, 'ransac_seed', integer(self.ransac_seed, 'ransac_seed', 0))
        if self.ground_ransac_max_points < 3:
            raise ValueError('ground_ransac_max_points: expected an integer >= 3, got '
                             f'{self.ground_ransac_max_points}')
        tilt = positive(self.ground_max_tilt_deg, 'ground_max_tilt_deg')
        if tilt > 90.0:
            raise ValueError(f'ground_max_tilt_deg: expected a number in (0, 90], got {tilt}')
        object.__setattr__(self, 'ground_max_tilt_deg', tilt)

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'perception'
                        ) -> 'PerceptionConfig':
        """
        Build a config from flat ROS-style parameters, e.g. {'perception.voxel_size_m': 0.1}.

        Unknown names under ``prefix`` raise ValueError naming them.
        """
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'perception option'))
