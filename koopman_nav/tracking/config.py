"""Parameters of the obstacle tracker: one frozen, validated dataclass (no rclpy)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
import math
import numbers

from koopman_nav.parameters import config_options
from koopman_nav.validation import boolean, integer, non_negative, positive

RIGHT_ANGLE_DEG = 90.0  # [deg] the elevation of the zenith (a field of view stays within +-)


@dataclass(frozen=True)
class TrackerConfig:
    """
    Parameters of :class:`koopman_nav.tracking.Tracker`.

    Attributes
    ----------
    ts: sampling period [s] of the track histories (the paper: Ts = 0.2 s, the scan period).
    gate_m: largest distance [m] between a detection and a track's constant-velocity predicted
        position for the two to be associated.
    gate_growth_m_s: the gate widens by this much per second since the track was last seen [m/s].
    confirm_hits: consecutive hits that make a tentative track confirmed.
    delete_after_s: a confirmed track missed for longer than this [s] while it could have been
        seen is deleted (a tentative one is deleted at its first miss). Without a sensor pose
        every miss counts; with one (``Tracker.update(..., sensor_position=...)``) the time
        the track's predicted sphere spent out of the sensor's field of view does not.
    unseen_delete_after_s: a confirmed track not seen for longer than this [s] is deleted even
        if it was out of view all along (>= delete_after_s): how long an obstacle passing
        over or under the UAV, out of the vertical field of view, is kept coasting
        (docs/design/tracking.md, "Unseen tracks").
    hidden_radius_growth_m_s: while a track is out of view its radius grows by this much per
        second hidden [m/s] (how far the unseen obstacle may have strayed from its predicted
        path; back to the measured radius when it is seen again; 0: no growth). Why 0.5 m/s:
        docs/design/tracking.md, "Hidden radius growth".
    sensor_vertical_fov_deg: (lowest, highest) elevation [deg] of the LiDAR's beams in the
        sensor frame (the simulator's lidar.vertical_fov_deg).
    sensor_min_range_m: closer returns are dropped [m] (perception's self_filter_radius_m).
    sensor_max_range_m: the LiDAR's range [m] (the simulator's lidar.range_m).
    occlusion_hides: a missed track whose predicted sphere is behind (overlaps, seen from the
        sensor) a nearer detection of the scan counts as hidden too, like one out of view
        (its returns merge into the nearer cluster or are shadowed; docs/design/tracking.md,
        "Occlusion").
    merge_hides: a detection whose sphere intersects the predicted spheres of two or more
        confirmed tracks and is larger than each by more than ``merge_min_excess_m`` is their
        merged cluster (two crossing obstacles): it updates none of them and starts no track,
        and they coast through the merge as hidden (docs/design/tracking.md,
        "Re-identification").
    merge_min_excess_m: how much larger [m] than each track it overlaps a merged cluster is.
    reid_window_s: a deleted confirmed track can be resumed for this long after it was last
        seen [s] (0: no re-identification): a detection no live track took, on its predicted
        path and of a consistent radius, resumes its id and history
        (:mod:`koopman_nav.tracking.reid`); missed coasting tracks are resumed the same way.
    reid_gate_m: the re-identification gate [m] around a lost track's constant-velocity
        predicted position, at no gap.
    reid_gate_growth_m_s: the re-identification gate widens by this much per second since the
        lost track was last seen [m/s].
    reid_velocity_horizon_s: a lost track is predicted through the gap at constant velocity
        for at most this long [s], then held where it got to.
    suppress_fragments: a detection no track took whose sphere intersects that of a track
        which took another detection of the scan is a fragment of that obstacle (a split
        cluster) and starts no track. Off by default: it changed nothing in the share of young
        tracks and cost a success in the Monte Carlo benchmark (docs/design/tracking.md).
    reid_radius_tolerance_m: the largest difference [m] between the detection's radius and the
        lost track's for the two to be re-identified.
    history_length: samples kept per track (the paper's buffer H, oldest dropped); 151 samples
        (30 s) is what the default Koopman predictor reads (KoopmanConfig().window_samples).
    savgol_window: Savitzky-Golay window [samples] of the history; shorter buffers use the
        longest odd window that fits (koopman_nav.prediction.smoothing).
    savgol_polyorder: Savitzky-Golay polynomial order.
    velocity_window: samples of smoothed history over which the velocity is differenced.
    radius_window: the radius is the median of the last this many radii (robust to partial
        views and to one bad cluster).

    """

    ts: float = 0.2
    gate_m: float = 1.0
    gate_growth_m_s: float = 1.0
    confirm_hits: int = 3
    delete_after_s: float = 1.0
    unseen_delete_after_s: float = 4.0
    hidden_radius_growth_m_s: float = 0.5
    sensor_vertical_fov_deg: tuple[float, float] = (-15.0, 15.0)
    sensor_min_range_m: float = 0.5
    sensor_max_range_m: float = 20.0
    occlusion_hides: bool = True
    merge_hides: bool = False
    merge_min_excess_m: float = 0.2
    reid_window_s: float = 8.0
    reid_gate_m: float = 1.5
    reid_gate_growth_m_s: float = 0.5
    reid_radius_tolerance_m: float = 0.5
    reid_velocity_horizon_s: float = 1.0
    suppress_fragments: bool = False
    history_length: int = 151
    savgol_window: int = 11
    savgol_polyorder: int = 2
    velocity_window: int = 3
    radius_window: int = 10

    def __post_init__(self) -> None:
        for name in ('ts', 'gate_m', 'delete_after_s', 'unseen_delete_after_s',
                     'sensor_max_range_m', 'reid_gate_m', 'reid_radius_tolerance_m'):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        for name in ('gate_growth_m_s', 'hidden_radius_growth_m_s', 'reid_window_s',
                     'reid_gate_growth_m_s', 'reid_velocity_horizon_s',
                     'merge_min_excess_m'):
            object.__setattr__(self, name, non_negative(getattr(self, name), name))
        for name in ('merge_hides', 'suppress_fragments'):
            object.__setattr__(self, name, boolean(getattr(self, name), name))
        if self.unseen_delete_after_s < self.delete_after_s:
            raise ValueError(f'unseen_delete_after_s: expected >= delete_after_s '
                             f'({self.delete_after_s}), got {self.unseen_delete_after_s}')
        min_range = self.sensor_min_range_m
        if isinstance(min_range, bool) or not isinstance(min_range, numbers.Real) or not (
                math.isfinite(min_range) and 0.0 <= min_range < self.sensor_max_range_m):
            raise ValueError(f'sensor_min_range_m: expected a number in [0, '
                             f'sensor_max_range_m), got {min_range!r}')
        object.__setattr__(self, 'sensor_min_range_m', float(min_range))
        fov = tuple(self.sensor_vertical_fov_deg)
        if len(fov) != 2 or any(isinstance(v, bool) or not isinstance(v, numbers.Real)
                                for v in fov) or not (
                -RIGHT_ANGLE_DEG <= fov[0] < fov[1] <= RIGHT_ANGLE_DEG):
            raise ValueError(f'sensor_vertical_fov_deg: expected (lowest, highest) in '
                             f'[-90, 90] deg, lowest < highest, got {fov!r}')
        object.__setattr__(self, 'sensor_vertical_fov_deg', tuple(float(v) for v in fov))
        for name, low in (('confirm_hits', 1), ('history_length', 2), ('savgol_window', 0),
                          ('savgol_polyorder', 0), ('velocity_window', 1),
                          ('radius_window', 1)):
            object.__setattr__(self, name, integer(getattr(self, name), name, low))

    @classmethod
    def from_parameters(cls, parameters: Mapping[str, object], prefix: str = 'tracking'
                        ) -> 'TrackerConfig':
        """Build a config from flat ROS-style parameters, e.g. {'tracking.gate_m': 1.0}."""
        return cls(**config_options(parameters, prefix, (f.name for f in fields(cls)),
                                    'tracking option'))
