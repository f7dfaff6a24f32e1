"""The LiDAR's ray caster solves only the rays that hit: the same ranges as solving them all."""

from koopman_nav.sim.lidar import beam_directions, ray_ranges, Shapes
from koopman_nav.sim.scenario import LidarSpec
import numpy as np
import pytest


def _dense_ranges(origin, directions, shapes):
    """Every (ray, shape) pair solved, as the caster did before it culled them."""
    ranges = np.full(directions.shape[0], np.inf)
    dz = directions[:, 2]
    if origin[2] > 0.0:
        ranges[dz < 0.0] = -origin[2] / dz[dz < 0.0]
    if shapes.sphere_radii.size:
        offsets = shapes.sphere_centers - origin
        along = directions @ offsets.T
        inside = np.einsum('ij,ij->i', offsets, offsets) - shapes.sphere_radii ** 2
        disc = along ** 2 - inside
        root = np.sqrt(np.where(disc >= 0.0, disc, 0.0))
        distance = np.where(inside > 0.0, along - root, along + root)
        distance = np.where((disc >= 0.0) & (distance > 0.0), distance, np.inf)
        ranges = np.minimum(ranges, distance.min(axis=1))
    for base, radius, height in zip(shapes.cylinder_bases, shapes.cylinder_radii,
                                    shapes.cylinder_heights):
        rel = origin[:2] - base[:2]
        a = np.sum(directions[:, :2] ** 2, axis=1)
        b = directions[:, :2] @ rel
        c = rel @ rel - radius ** 2
        disc = b ** 2 - a * c
        valid = (disc >= 0.0) & (a > 0.0)
        root = np.sqrt(np.where(valid, disc, 0.0))
        safe_a = np.where(a > 0.0, a, 1.0)
        side = (-b - root) / safe_a if c > 0.0 else (-b + root) / safe_a
        z = origin[2] + side * dz
        best = np.where(valid & (side > 0.0) & (z >= base[2]) & (z <= base[2] + height), side,
                        np.inf)
        safe_dz = np.where(dz != 0.0, dz, 1.0)
        for plane in (base[2] + height, base[2]):
            distance = (plane - origin[2]) / safe_dz
            x, y = rel[0] + distance * directions[:, 0], rel[1] + distance * directions[:, 1]
            cap = (dz != 0.0) & (distance > 0.0) & (x * x + y * y <= radius ** 2)
            best = np.minimum(best, np.where(cap, distance, np.inf))
        ranges = np.minimum(ranges, best)
    return ranges


@pytest.mark.parametrize('seed', range(12))
def test_culled_ranges_equal_the_dense_ones(seed):
    rng = np.random.default_rng(seed)
    directions = np.vstack([beam_directions(LidarSpec(horizontal_samples=360)),
                            [[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]]])  # vertical rays too
    spheres, cylinders = int(rng.integers(0, 6)), int(rng.integers(0, 4))
    origin = np.array([*rng.uniform(-3.0, 3.0, 2), rng.uniform(-1.0, 5.0)])
    shapes = Shapes(rng.uniform(-8.0, 8.0, (spheres, 3)), rng.uniform(0.2, 2.0, spheres),
                    rng.uniform(-8.0, 8.0, (cylinders, 3)), rng.uniform(0.2, 2.0, cylinders),
                    rng.uniform(0.5, 5.0, cylinders))
    if seed % 3 == 0 and cylinders:
        shapes.cylinder_bases[0, :2] = origin[:2]  # the sensor above, below or inside it
    if seed % 4 == 0 and spheres:
        shapes.sphere_centers[0] = origin  # the sensor inside a sphere
    np.testing.assert_allclose(ray_ranges(origin, directions, shapes),
                               _dense_ranges(origin, directions, shapes), rtol=1e-12)
