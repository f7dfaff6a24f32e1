"""
Simulator benchmark: LiDAR scan time (analytic numpy vs open3d) and headless real-time factor.

``python -m koopman_nav.bench.sim [--scenario PATH] [--scans N] [--seconds S]`` prints the median
and 90th percentile of a full scan of the scenario (28,800 rays with the default LiDAR; the
issue's bound is 10 ms median), the same scan through open3d's RaycastingScene rebuilt per scan
(the obstacles move; spheres meshed), and the real-time factor of the headless World stepped at
the scenario's control period with a LiDAR scan at the LiDAR rate.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import time

from koopman_nav.sim import load_scenario, World
from koopman_nav.sim.lidar import rotation_matrix
import numpy as np

SCENARIO = Path(__file__).resolve().parents[2] / 'config' / 'scenarios' / 'paper_three_movers.yaml'
MESH_RESOLUTION = 20  # [-] open3d sphere/cylinder mesh resolution (faceting error ~ r / 100)
PERCENTILE = 90.0  # [%] reported tail of the scan times
COMMAND_M_S = (1.0, 0.0, 0.0)  # [m/s] velocity reference of the real-time-factor run


def _open3d_scan(world: World) -> np.ndarray:
    """Ray-cast the world's scan with open3d (ranges only, no noise): (N,) ranges [m]."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    truth = world.obstacles_truth()
    for spec, center, height in zip(world.scenario.obstacles, truth.centers, truth.heights):
        if spec.shape == 'sphere':
            mesh = o3d.geometry.TriangleMesh.create_sphere(spec.radius, MESH_RESOLUTION)
        else:
            mesh = o3d.geometry.TriangleMesh.create_cylinder(spec.radius, height,
                                                             MESH_RESOLUTION)
        mesh.translate(center)
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    state = world.uav_state()
    directions = world.lidar.directions @ rotation_matrix(state.orientation).T
    rays = np.hstack([np.broadcast_to(state.position, directions.shape), directions])
    hits = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))['t_hit'].numpy()
    ground = np.where(directions[:, 2] < 0, -state.position[2] / np.minimum(
        directions[:, 2], -1e-12), np.inf)
    return np.minimum(hits, ground)


def _times_ms(function, repeats: int) -> np.ndarray:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * np.array(times)


def main(argv: list[str] | None = None) -> None:
    """Measure and print the scan times and the real-time factor."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--scenario', default=str(SCENARIO))
    parser.add_argument('--scans', type=int, default=200)
    parser.add_argument('--seconds', type=float, default=40.0, help='simulated time [s]')
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    world = World(scenario, seed=0)
    rays = world.lidar.directions.shape[0]
    numpy_ms = _times_ms(world.lidar_scan, args.scans)
    print(f'{scenario.name}: {len(scenario.obstacles)} obstacles, {rays} rays per scan')
    print(f'numpy scan : median {np.median(numpy_ms):.2f} ms, '
          f'p{PERCENTILE:.0f} {np.percentile(numpy_ms, PERCENTILE):.2f} ms')
    try:
        _open3d_scan(world)
        open3d_ms = _times_ms(lambda: _open3d_scan(world), args.scans)
        print(f'open3d scan: median {np.median(open3d_ms):.2f} ms, '
              f'p{PERCENTILE:.0f} {np.percentile(open3d_ms, PERCENTILE):.2f} ms '
              f'(RaycastingScene rebuilt per scan)')
    except ImportError:
        print('open3d scan: open3d not installed')
    world = World(scenario, seed=0)
    steps = int(round(args.seconds / scenario.ts))
    scan_every = max(1, int(round(1.0 / (scenario.lidar.rate_hz * scenario.ts))))
    start = time.perf_counter()
    for step in range(steps):
        world.step(COMMAND_M_S, scenario.ts)
        if step % scan_every == 0:
            world.lidar_scan()
    wall_s = time.perf_counter() - start
    print(f'headless world: {world.time_s:.1f} s simulated in {wall_s:.3f} s wall, '
          f'real-time factor {world.time_s / wall_s:.0f} (UAV at '
          f'{world.uav.config.physics_rate_hz:.0f} Hz, scans at {scenario.lidar.rate_hz:g} Hz)')


if __name__ == '__main__':
    main()
