"""
A spinning multi-channel LiDAR, ray-cast analytically against spheres, cylinders and ground.

The beams are ``channels`` elevations spread evenly over the vertical field of view, each sampled
at ``horizontal_samples`` azimuths per revolution; a scan is taken at one instant (no motion
distortion). All rays start at the sensor, so each shape needs one matrix product and a masked
quadratic (why not open3d's RaycastingScene: docs/design/sim.md, "Analytic ray casting").

Returns beyond ``range_m`` are dropped, Gaussian noise of ``noise_std_m`` is added along each
ray, and optionally ``self_points`` airframe returns are appended (perception must drop them).
The sensor frame ``lidar`` is the UAV body frame: x forward, y left, z up, centred on the UAV.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

from koopman_nav.sim.scenario import LidarSpec
import numpy as np
from numpy.typing import NDArray

SELF_POINT_RADIUS_M = 0.25  # [m] horizontal distance of the airframe returns (arms, props)
SELF_POINT_DROP_M = 0.08  # [m] the airframe returns lie up to this far below the sensor
GROUND_Z_M = 0.0  # [m] height of the ground plane


@dataclass(frozen=True)
class Shapes:
    """
    The obstacles at one instant, split by shape (ENU map frame).

    ``sphere_centers`` (S, 3) [m] and ``sphere_radii`` (S,) [m]; ``cylinder_bases`` (C, 3) [m]
    (the centre of the bottom disc), ``cylinder_radii`` (C,) [m], ``cylinder_heights`` (C,) [m].
    """

    sphere_centers: NDArray[np.float64]
    sphere_radii: NDArray[np.float64]
    cylinder_bases: NDArray[np.float64]
    cylinder_radii: NDArray[np.float64]
    cylinder_heights: NDArray[np.float64]


def rotation_matrix(quaternion_xyzw: NDArray[np.float64]) -> NDArray[np.float64]:
    """Return the (3, 3) rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = quaternion_xyzw / np.linalg.norm(quaternion_xyzw)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def beam_directions(spec: LidarSpec) -> NDArray[np.float64]:
    """
    Return unit ray directions (channels * horizontal_samples, 3) in the sensor frame.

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
    """
    Distance along each unit ray to the first surface: ground, sphere or cylinder.

    Args:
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
        # (S, N); the product in the (N, S) order keeps the ranges bit for bit as before
        along_all = np.ascontiguousarray((directions @ offsets.T).T)
        inside_all = np.einsum('ij,ij->i', offsets, offsets) - shapes.sphere_radii ** 2  # (S,)
        # Only the rays that hit a sphere are solved (a few percent of a scan), sphere by sphere.
        for along, inside in zip(along_all, inside_all):
            rays = np.flatnonzero(along * along - inside >= 0.0)
            if rays.size == 0:
                continue
            hit_along = along[rays]
            root = np.sqrt(hit_along ** 2 - inside)
            distance = hit_along - root if inside > 0.0 else hit_along + root
            distance = np.where(distance > 0.0, distance, np.inf)
            ranges[rays] = np.minimum(ranges[rays], distance)
    if shapes.cylinder_radii.size:
        np.minimum(ranges, _cylinder_ranges(origin, directions, shapes), out=ranges)
    return ranges


def _cylinder_ranges(origin: NDArray[np.float64], directions: NDArray[np.float64],
                     shapes: Shapes) -> NDArray[np.float64]:
    """
    (N,) distance to the first vertical cylinder (side wall or caps); inf for none.

    A ray meets a cylinder (wall or cap) only if its horizontal projection crosses the circle,
    or, vertical, starts above or below it: only those (ray, cylinder) pairs are solved.
    """
    bottoms = shapes.cylinder_bases[:, 2]
    tops = bottoms + shapes.cylinder_heights
    radii = shapes.cylinder_radii
    rel = origin[:2] - shapes.cylinder_bases[:, :2]  # (C, 2)
    dxy = directions[:, :2]
    a_all = np.einsum('ij,ij->i', dxy, dxy)  # (N,)
    b_all = dxy @ rel.T  # (N, C)
    c_all = np.einsum('ij,ij->i', rel, rel) - radii ** 2  # (C,)
    disc_all = b_all ** 2 - a_all[:, None] * c_all
    candidate = ((disc_all >= 0.0) & (a_all[:, None] > 0.0)) | (
        (a_all[:, None] == 0.0) & (c_all <= 0.0))
    best = np.full(directions.shape[0], np.inf)
    for cylinder in range(radii.size):
        rays = np.flatnonzero(candidate[:, cylinder])
        if rays.size == 0:
            continue
        a, b, c = a_all[rays], b_all[rays, cylinder], c_all[cylinder]
        disc = disc_all[rays, cylinder]
        dz = directions[rays, 2]
        valid = (disc >= 0.0) & (a > 0.0)
        safe_a = np.where(a > 0.0, a, 1.0)
        root = np.sqrt(np.where(valid, disc, 0.0))
        side = (-b - root) / safe_a if c > 0.0 else (-b + root) / safe_a
        z_side = origin[2] + side * dz
        side = np.where(valid & (side > 0.0) & (z_side >= bottoms[cylinder])
                        & (z_side <= tops[cylinder]), side, np.inf)
        safe_dz = np.where(dz != 0.0, dz, 1.0)
        for plane in (tops[cylinder], bottoms[cylinder]):
            distance = (plane - origin[2]) / safe_dz
            x = rel[cylinder, 0] + distance * directions[rays, 0]
            y = rel[cylinder, 1] + distance * directions[rays, 1]
            on_cap = (dz != 0.0) & (distance > 0.0) & (x * x + y * y <= radii[cylinder] ** 2)
            side = np.minimum(side, np.where(on_cap, distance, np.inf))
        best[rays] = np.minimum(best[rays], side)
    return best


class Lidar:
    """
    The LiDAR of a scenario: fixed beam pattern, its own seeded noise generator.

    Args:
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
        """
        One revolution: the returns (K, 3) [m] in the sensor frame, self points last.

        Args:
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
