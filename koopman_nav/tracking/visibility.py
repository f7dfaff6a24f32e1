"""
Which obstacle spheres the LiDAR cannot see from where it is: outside its field of view.

The sensor sees the directions whose elevation (in the sensor frame: x forward, y left, z up)
lies in its vertical field of view, at ranges between its minimum range (the returns perception
drops as the airframe's own) and its maximum range; every azimuth. A sphere is out of view when
no part of it is inside that region: its nearest point lies beyond the maximum range, its
farthest point within the minimum range, or its whole angular extent (the centre's elevation
+- asin(radius / distance)) above the highest or below the lowest beam. A sphere that contains
the sensor is in view. No rclpy.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)  # the level sensor (its frame aligned with map)


def rotation_from_quaternion(quaternion_xyzw: ArrayLike) -> NDArray[np.float64]:
    """
    Return the (3, 3) rotation from the sensor frame to ``map`` of a quaternion (x, y, z, w).

    Raises
    ------
    ValueError: not 4 finite numbers, or the zero quaternion.

    """
    q = np.asarray(quaternion_xyzw, dtype=np.float64)
    norm = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
    if q.shape != (4,) or not np.all(np.isfinite(q)) or not norm > 0.0:
        raise ValueError(f'sensor orientation: expected a non-zero quaternion x y z w, got {q}')
    x, y, z, w = q / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def out_of_view(centres: ArrayLike, radii: ArrayLike, sensor_position: ArrayLike,
                sensor_orientation_xyzw: ArrayLike, vertical_fov_deg: tuple[float, float],
                min_range_m: float, max_range_m: float) -> NDArray[np.bool_]:
    """
    Whether each sphere lies wholly outside the sensor's field of view.

    Args:
    ----
    centres: (N, 3) sphere centres [m, map].
    radii: (N,) sphere radii [m].
    sensor_position: (3,) the sensor's position [m, map].
    sensor_orientation_xyzw: (4,) the sensor's attitude in ``map`` (:data:`IDENTITY_XYZW`:
        level).
    vertical_fov_deg: the elevations (lowest, highest) [deg] of the outermost beams.
    min_range_m, max_range_m: the ranges [m] between which returns are kept.

    Returns
    -------
    (N,) True where no part of the sphere can be seen.

    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    rotation = rotation_from_quaternion(sensor_orientation_xyzw)
    offsets = (centres - np.asarray(sensor_position, dtype=np.float64)) @ rotation  # sensor
    distances = np.linalg.norm(offsets, axis=1)
    inside = distances <= radii
    safe = np.where(inside, 1.0, distances)
    half_angle = np.arcsin(np.clip(radii / safe, 0.0, 1.0))
    elevation = np.arctan2(offsets[:, 2], np.hypot(offsets[:, 0], offsets[:, 1]))
    low, high = np.radians(vertical_fov_deg[0]), np.radians(vertical_fov_deg[1])
    hidden = ((elevation - half_angle > high) | (elevation + half_angle < low)
              | (distances - radii > max_range_m) | (distances + radii < min_range_m))
    return hidden & ~inside


def occluded(centres: ArrayLike, radii: ArrayLike, sensor_position: ArrayLike,
             occluder_centres: ArrayLike, occluder_radii: ArrayLike) -> NDArray[np.bool_]:
    """
    Whether each sphere is behind one of the occluders, seen from the sensor.

    A sphere counts as occluded when its angular disc (centre direction +- asin(r / d)) overlaps
    that of a sphere nearer to the sensor: its returns then merge with the nearer one's cluster
    or are shadowed by it, so a missed detection is expected, not evidence it is gone.

    Args:
    ----
    centres: (N, 3), radii: (N,): the spheres [m, map]; occluder_centres: (K, 3),
    occluder_radii: (K,): what the sensor sees this scan [m, map]; sensor_position: (3,) [m].

    Returns
    -------
    (N,) True where a nearer occluder overlaps the sphere's disc.

    """
    centres, radii, others, other_radii = _sphere_pairs(centres, radii, occluder_centres,
                                                        occluder_radii)
    if centres.shape[0] == 0 or others.shape[0] == 0:
        return np.zeros(centres.shape[0], dtype=bool)
    sensor = np.asarray(sensor_position, dtype=np.float64)
    rays, other_rays = centres - sensor, others - sensor
    distances = np.linalg.norm(rays, axis=1)
    other_distances = np.linalg.norm(other_rays, axis=1)
    # A sphere containing the sensor has a half-angle of pi / 2: it hides everything behind it.
    half = np.arcsin(np.clip(radii / np.maximum(distances, 1e-12), 0.0, 1.0))
    other_half = np.arcsin(np.clip(other_radii / np.maximum(other_distances, 1e-12), 0.0, 1.0))
    cosines = (rays @ other_rays.T) / np.maximum(np.outer(distances, other_distances), 1e-12)
    separation = np.arccos(np.clip(cosines, -1.0, 1.0))  # (N, K)
    nearer = other_distances[None, :] < distances[:, None]
    overlaps = separation < half[:, None] + other_half[None, :]
    return np.any(nearer & overlaps, axis=1)


def merged(centres: ArrayLike, radii: ArrayLike, detected_centres: ArrayLike,
           detected_radii: ArrayLike) -> NDArray[np.bool_]:
    """
    Whether each sphere overlaps one of the detections: its cluster may have merged into it.

    Two obstacles that cross give one cluster, and one detection, while they touch; the track
    that lost the detection to the other is then not gone but hidden in the merged cluster.

    Args:
    ----
    centres: (N, 3), radii: (N,): the spheres [m, map] (the missed tracks' predictions);
    detected_centres: (K, 3), detected_radii: (K,): this scan's detections [m, map].

    Returns
    -------
    (N,) True where the sphere intersects a detection's sphere.

    """
    return np.any(sphere_overlaps(centres, radii, detected_centres, detected_radii), axis=1)


def sphere_overlaps(centres: ArrayLike, radii: ArrayLike, other_centres: ArrayLike,
                    other_radii: ArrayLike) -> NDArray[np.bool_]:
    """Return (N, K): True where sphere n of (N, 3), (N,) intersects sphere k of the others."""
    centres, radii, others, other_radii = _sphere_pairs(centres, radii, other_centres,
                                                        other_radii)
    distances = np.linalg.norm(centres[:, None, :] - others[None, :, :], axis=2)
    return distances < radii[:, None] + other_radii[None, :]


def _sphere_pairs(centres: ArrayLike, radii: ArrayLike, other_centres: ArrayLike,
                  other_radii: ArrayLike) -> tuple[NDArray[np.float64], ...]:
    """Return the two sets of spheres as float arrays: (N, 3), (N,), (K, 3), (K,)."""
    return (np.asarray(centres, dtype=np.float64).reshape(-1, 3),
            np.asarray(radii, dtype=np.float64).reshape(-1),
            np.asarray(other_centres, dtype=np.float64).reshape(-1, 3),
            np.asarray(other_radii, dtype=np.float64).reshape(-1))
