"""A spinning multi-channel LiDAR, ray-cast analytically against spheres, cylinders and ground.

The beams are ``channels`` elevations spread evenly over the vertical field of view, each sampled
at ``horizontal_samples`` azimuths per revolution; a scan is taken at one instant (no motion
distortion). All rays start at the sensor, so each shape needs one matrix product and a masked
quadratic: for the paper's 28,800-ray scan of 3 spheres this is far below a millisecond per
shape (``python -m koopman_nav.bench.sim`` measures it against open3d's RaycastingScene, which
must rebuild its BVH every scan because the obstacles move and meshes the spheres).

Returns beyond ``range_m`` are dropped, Gaussian noise of ``noise_std_m`` is added along each
ray, and optionally ``self_points`` airframe returns are appended (perception must drop them).
The sensor frame ``lidar`` is the UAV body frame: x forward, y left, z up, centred on the UAV.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import NDArray

from koopman_nav.sim.scenario import LidarSpec

SELF_POINT_RADIUS_M = 0.25  # [m] horizontal distance of the airframe returns (arms, props)
SELF_POINT_DROP_M = 0.08  # [m] the airframe returns lie up to this far below the sensor
GROUND_Z_M = 0.0  # [m] height of the ground plane


@dataclass(frozen=True)
class Shapes:
    """The obstacles at one instant, split by shape (ENU map frame).

    ``sphere_centers`` (S, 3) [m] and ``sphere_radii`` (S,) [m]; ``cylinder_bases`` (C, 3) [m]
    (the centre of the bottom disc), ``cylinder_radii`` (C,) [m], ``cylinder_heights`` (C,) [m].
    """

    sphere_centers: NDArray[np.float64]
    sphere_radii: NDArray[np.float64]
    cylinder_bases: NDArray[np.float64]
    cylinder_radii: NDArray[np.float64]
    cylinder_heights: NDArray[np.float64]


def rotation_matrix(quaternion_xyzw: NDArray[np.float64]) -> NDArray[np.float64]:
    """The (3, 3) rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = quaternion_xyzw / np.linalg.norm(quaternion_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def beam_directions(spec: LidarSpec) -> NDArray[np.float64]:
    """Unit ray directions (channels * horizontal_samples, 3) in the sensor frame.

    Ordered azimuth-major, as a spinning sensor fires: all channels at azimuth 0, then the next.
    """
    low, high = spec.vertical_fov_deg
    elevation = np.radians(np.linspace(low, high, spec.channels))
    azimuth = 2.0 * math.pi * np.arange(spec.horizontal_samples) / spec.horizontal_samples
    az, el = np.meshgrid(azimuth, elevation, indexing='ij')
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)],
                          axis=-1)
    return directions.reshape(-1, 3)


def ray_ranges(origin: NDArray[np.float64], directions: NDArray[np.float64],
               shapes: Shapes) -> NDArray[np.float64]:
    """Distance along each unit ray to the first surface: ground, sphere or cylinder.

    Args
    ----
    origin: (3,) common start of the rays [m, map].
    directions: (N, 3) unit directions in the map frame.
    shapes: the obstacles.

    Returns
    -------
    (N,) ranges [m]; inf where a ray hits nothing.
    """
    ranges = np.full(directions.shape[0], np.inf)
    dz = directions[:, 2]
    height = origin[2] - GROUND_Z_M
    if height > 0.0:
        down = dz < 0.0
        ranges[down] = -height / dz[down]
    if shapes.sphere_radii.size:
        offsets = shapes.sphere_centers - origin  # (S, 3)
        along = directions @ offsets.T  # (N, S)
        inside = np.einsum('ij,ij->i', offsets, offsets) - shapes.sphere_radii ** 2  # (S,)
        disc = along ** 2 - inside
        hit = disc >= 0.0
        root = np.sqrt(np.where(hit, disc, 0.0))
        distance = np.where(inside > 0.0, along - root, along + root)
        distance = np.where(hit & (distance > 0.0), distance, np.inf)
        np.minimum(ranges, distance.min(axis=1), out=ranges)
    if shapes.cylinder_radii.size:
        np.minimum(ranges, _cylinder_ranges(origin, directions, shapes), out=ranges)
    return ranges


def _cylinder_ranges(origin: NDArray[np.float64], directions: NDArray[np.float64],
                     shapes: Shapes) -> NDArray[np.float64]:
    """(N,) distance to the first vertical cylinder (side wall or caps); inf for none."""
    bottoms = shapes.cylinder_bases[:, 2]
    tops = bottoms + shapes.cylinder_heights
    radii = shapes.cylinder_radii
    rel = origin[:2] - shapes.cylinder_bases[:, :2]  # (C, 2)
    dxy = directions[:, :2]
    a = np.einsum('ij,ij->i', dxy, dxy)[:, None]  # (N, 1)
    b = dxy @ rel.T  # (N, C)
    c = np.einsum('ij,ij->i', rel, rel) - radii ** 2  # (C,)
    disc = b ** 2 - a * c
    valid = (disc >= 0.0) & (a > 0.0)
    safe_a = np.where(a > 0.0, a, 1.0)
    root = np.sqrt(np.where(valid, disc, 0.0))
    side = np.where(c > 0.0, (-b - root) / safe_a, (-b + root) / safe_a)
    z_side = origin[2] + side * directions[:, 2:3]
    side = np.where(valid & (side > 0.0) & (z_side >= bottoms) & (z_side <= tops), side, np.inf)
    best = side.min(axis=1)
    dz = directions[:, 2:3]
    safe_dz = np.where(dz != 0.0, dz, 1.0)
    for plane in (tops, bottoms):
        distance = (plane - origin[2]) / safe_dz  # (N, C)
        x = rel[:, 0] + distance * directions[:, 0:1]
        y = rel[:, 1] + distance * directions[:, 1:2]
        on_cap = (dz != 0.0) & (distance > 0.0) & (x * x + y * y <= radii ** 2)
        np.minimum(best, np.where(on_cap, distance, np.inf).min(axis=1), out=best)
    return best


class Lidar:
    """The LiDAR of a scenario: fixed beam pattern, its own seeded noise generator.

    Args
    ----
    spec: channels, field of view, resolution, range, rate, noise and self points.
    rng: the generator of the range noise and the self points.
    """

    def __init__(self, spec: LidarSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.directions = beam_directions(spec)  # (N, 3) sensor frame
        self._rng = rng

    def scan(self, position: NDArray[np.float64], orientation_xyzw: NDArray[np.float64],
             shapes: Shapes) -> NDArray[np.float64]:
        """One revolution: the returns (K, 3) [m] in the sensor frame, self points last.

        Args
        ----
        position: (3,) sensor position [m, map].
        orientation_xyzw: (4,) sensor attitude in the map frame.
        shapes: the obstacles at the scan instant.
        """
        rotation = rotation_matrix(orientation_xyzw)
        world_directions = self.directions @ rotation.T
        ranges = ray_ranges(position, world_directions, shapes)
        keep = ranges <= self.spec.range_m
        ranges = ranges[keep]
        if self.spec.noise_std_m > 0.0:
            ranges = ranges + self.spec.noise_std_m * self._rng.standard_normal(ranges.size)
        points = self.directions[keep] * ranges[:, None]
        if self.spec.self_points:
            points = np.vstack([points, self._self_points(self.spec.self_points)])
        return points

    def _self_points(self, count: int) -> NDArray[np.float64]:
        """``count`` returns from the airframe (K, 3) [m], around and just below the sensor."""
        angle = self._rng.uniform(0.0, 2.0 * math.pi, count)
        drop = self._rng.uniform(0.0, SELF_POINT_DROP_M, count)
        return np.stack([SELF_POINT_RADIUS_M * np.cos(angle),
                         SELF_POINT_RADIUS_M * np.sin(angle), -drop], axis=1)
