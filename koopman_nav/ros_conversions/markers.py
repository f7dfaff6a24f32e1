"""The RViz views: the plan as a nav_msgs/Path, predictions, planes and tracks as markers."""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, PoseStamped
from koopman_nav.nodes.topics import PREDICTIONS_NAMESPACE
from koopman_nav.ros_conversions.stamps import NANOSECONDS_PER_SECOND, seconds_to_stamp
from koopman_nav.sim.uav import quaternion_from_z_axis
from nav_msgs.msg import Path
import numpy as np
from numpy.typing import ArrayLike
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

if TYPE_CHECKING:
    from koopman_nav.pipeline import ControlOutput

MARKER_ALPHA = 0.5  # [-] opacity of the obstacle spheres
LABEL_HEIGHT_M = 0.3  # [m] text height of the id labels


PREDICTION_LINE_WIDTH_M = 0.05  # [m] width of a predicted-path line
PREDICTION_RADIUS_ALPHA = 0.15  # [-] opacity of the calibrated-radius spheres along a path
PREDICTION_RADIUS_NAMESPACE = 'prediction_radius'
PLANE_SIZE_M = 2.0  # [m] edge of the square that draws a constraint plane
PLANE_THICKNESS_M = 0.02  # [m]


def positions_to_path(positions: ArrayLike, frame_id: str, stamp_s: float) -> Path:
    """Return a nav_msgs/Path through ``positions`` (N, 3) [m] (identity orientations)."""
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    path = Path(header=header)
    for position in np.asarray(positions, dtype=float):
        pose = PoseStamped(header=header)
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = map(float, position)
        pose.pose.orientation.w = 1.0
        path.poses.append(pose)
    return path


def plan_to_markers(predicted_paths: Sequence[ArrayLike], plane_points: ArrayLike,
                    plane_normals: ArrayLike, frame_id: str, stamp_s: float,
                    prediction_radii: Sequence[ArrayLike | None] | None = None
                    ) -> MarkerArray:
    """
    Return the MPC's view for RViz as a MarkerArray.

    A DELETEALL, each obstacle's predicted path (LINE_STRIP, ns 'predictions'), its calibrated
    radius per step (faint spheres around the predicted centres, ns 'prediction_radius': the
    true centre lies inside at the predictor's coverage) and its chosen constraint plane (a
    thin square, ns 'constraints').

    Parameters
    ----------
    predicted_paths
        Per obstacle, (H + 1, 3) predicted centres [m].
    plane_points
        (M, 3) a point of each plane [m].
    plane_normals
        (M, 3) unit normals (the plane's side away from the obstacle is the allowed one).
    frame_id
        The header frame.
    stamp_s
        The header stamp [s].
    prediction_radii
        Per obstacle, (H + 1,) calibrated radius per step [m] or None (no radius drawn);
        None for all: none drawn. Steps with a radius of 0 (the current one) are skipped.

    """
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    radii = list(prediction_radii) if prediction_radii is not None else []
    sphere_id = 0
    for index, path in enumerate(predicted_paths):
        centres = np.asarray(path, dtype=float).reshape(-1, 3)
        steps = radii[index] if index < len(radii) else None
        for centre, radius in zip(centres, () if steps is None else
                                  np.asarray(steps, dtype=float).reshape(-1)):
            if not (np.isfinite(radius) and radius > 0.0 and np.isfinite(centre).all()):
                continue
            marker = Marker(header=header, type=Marker.SPHERE, action=Marker.ADD, id=sphere_id,
                            ns=PREDICTION_RADIUS_NAMESPACE)
            sphere_id += 1
            marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = map(
                float, centre)
            marker.pose.orientation.w = 1.0
            marker.scale.x = marker.scale.y = marker.scale.z = 2.0 * float(radius)
            marker.color.g, marker.color.a = 1.0, PREDICTION_RADIUS_ALPHA
            markers.append(marker)
    for index, path in enumerate(predicted_paths):
        marker = Marker(header=header, type=Marker.LINE_STRIP, action=Marker.ADD, id=index,
                        ns=PREDICTIONS_NAMESPACE)
        marker.scale.x = PREDICTION_LINE_WIDTH_M
        marker.color.g, marker.color.a = 1.0, 1.0
        marker.pose.orientation.w = 1.0
        marker.points = [Point(x=float(x), y=float(y), z=float(z))
                         for x, y, z in np.asarray(path, dtype=float)]
        markers.append(marker)
    normals = np.asarray(plane_normals, dtype=float).reshape(-1, 3)
    for index, (point, normal) in enumerate(zip(np.asarray(plane_points, dtype=float)
                                                .reshape(-1, 3), normals)):
        marker = Marker(header=header, type=Marker.CUBE, action=Marker.ADD, id=index,
                        ns='constraints')
        marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = map(float,
                                                                                     point)
        q = quaternion_from_z_axis(normal / np.linalg.norm(normal))
        (marker.pose.orientation.x, marker.pose.orientation.y, marker.pose.orientation.z,
         marker.pose.orientation.w) = map(float, q)
        marker.scale.x = marker.scale.y = PLANE_SIZE_M
        marker.scale.z = PLANE_THICKNESS_M
        marker.color.b, marker.color.a = 1.0, MARKER_ALPHA
        markers.append(marker)
    return MarkerArray(markers=markers)


def control_output_to_markers(output: ControlOutput, frame_id: str, stamp_s: float
                              ) -> MarkerArray:
    """
    Return :func:`plan_to_markers` of one control step: its predictions and half-spaces.

    The planes are the ones the plan carries (``Plan.half_space_*``) at its first planned step
    (mu = 1), so the drawing shows what the QP kept, uncertainty margin and command latency
    included.
    """
    paths = [prediction.positions for prediction in output.predictions]
    radii = [prediction.prediction_radius_m for prediction in output.predictions]
    plan = output.plan
    if plan.half_space_normals.shape[0] == 0:
        points = normals = np.zeros((0, 3))
    else:
        points, normals = plan.half_space_points_m[:, 1], plan.half_space_normals[:, 1]
    return plan_to_markers(paths, points, normals, frame_id, stamp_s, radii)


def tracks_to_markers(ids: ArrayLike, positions: ArrayLike, radii: ArrayLike, frame_id: str,
                      stamp_s: float, lifetime_s: float) -> MarkerArray:
    """
    Return a visualization_msgs/MarkerArray: a DELETEALL, then per track a sphere and a label.

    Parameters
    ----------
    ids
        (M,) track ids.
    positions
        (M, 3) [m].
    radii
        (M,) [m] (sphere diameter 2 r).
    frame_id
        The header frame.
    stamp_s
        The header stamp [s].
    lifetime_s
        The markers' lifetime [s].

    """
    header = Header(frame_id=frame_id, stamp=seconds_to_stamp(stamp_s))
    lifetime_ns = int(round(lifetime_s * NANOSECONDS_PER_SECOND))
    lifetime = Duration(sec=lifetime_ns // NANOSECONDS_PER_SECOND,
                        nanosec=lifetime_ns % NANOSECONDS_PER_SECOND)
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    for track_id, position, radius in zip(np.asarray(ids), np.asarray(positions, dtype=float),
                                          np.asarray(radii, dtype=float)):
        for namespace, kind in (('obstacles', Marker.SPHERE), ('ids', Marker.TEXT_VIEW_FACING)):
            marker = Marker(header=header, ns=namespace, id=int(track_id), type=kind,
                            action=Marker.ADD, lifetime=lifetime)
            marker.pose.position.x, marker.pose.position.y, marker.pose.position.z = (
                float(c) for c in position)
            marker.pose.orientation.w = 1.0
            if kind == Marker.SPHERE:
                marker.scale.x = marker.scale.y = marker.scale.z = 2.0 * float(radius)
                marker.color.r, marker.color.a = 1.0, MARKER_ALPHA
            else:
                marker.pose.position.z += float(radius) + LABEL_HEIGHT_M
                marker.scale.z = LABEL_HEIGHT_M
                marker.color.r = marker.color.g = marker.color.b = marker.color.a = 1.0
                marker.text = str(int(track_id))
            markers.append(marker)
    return MarkerArray(markers=markers)
