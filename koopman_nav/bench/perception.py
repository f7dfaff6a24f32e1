"""
Perception benchmark: per-stage times of detect() and the errors of both centre estimators.

``python -m koopman_nav.bench.perception [--scenario PATH] [--scans N] [--repeats R]`` flies the
UAV toward the goal through the scenario, takes a scan every ``--every-s`` seconds and runs
:func:`koopman_nav.perception.detect` on each with the sphere fit (the default) and with the
centroid of eq. EQ_cluster_c. It prints the median time of every stage and of the whole scan,
and, for every obstacle in LiDAR view (at least MIN_VIEW_POINTS returns), the centre and radius
errors against the simulator's ground truth (mean and 95th percentile). The simulated scan of
28,800 rays returns only the rays that hit something within range (about 9,000 points: the
upward half sees nothing), so a dense case is timed too: each scan repeated with 1 mm jitter
up to DENSE_POINTS points, the worst case of a 28,800-ray scan.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import time

from koopman_nav.perception import CENTRE_ESTIMATORS, detect, PerceptionConfig, Pose, STAGES
from koopman_nav.sim import load_scenario, World
import numpy as np
from numpy.typing import NDArray

SCENARIO = Path(__file__).resolve().parents[2] / 'config' / 'scenarios' / 'paper_three_movers.yaml'
MIN_VIEW_POINTS = 5  # [-] returns an obstacle needs to count as in view
VIEW_MARGIN_M = 0.05  # [m] a return this close to an obstacle's surface is one of its returns
MATCH_DISTANCE_M = 1.0  # [m] a detection farther than this from an in-view obstacle: a miss
DENSE_POINTS = 28_800  # [-] points of the dense timing case
DENSE_JITTER_M = 0.001  # [m] jitter of the repeated points of the dense case
PHYSICS_STEP_S = 0.01  # [s] world step between scans
SPEED_M_S = 1.0  # [m/s] UAV speed toward the goal
PERCENTILE = 95.0  # [%] reported error tail


def in_view(points_map: NDArray[np.float64], centres: NDArray[np.float64],
            reach_m: NDArray[np.float64]) -> NDArray[np.int64]:
    """
    Return the indices of the obstacles in view.

    In view: at least MIN_VIEW_POINTS of ``points_map`` (N, 3) within ``reach_m`` (M,) [m] of
    their centres (M, 3).
    """
    distance = np.linalg.norm(points_map[:, None, :] - centres[None], axis=2)
    return np.flatnonzero((distance <= reach_m[None]).sum(axis=0) >= MIN_VIEW_POINTS)


def run(scenario_path: Path, scans: int, repeats: int, every_s: float, seed: int
        ) -> dict[str, dict[str, object]]:
    """
    Time and score both estimators.

    Returns {estimator: {'times': {stage: [s]}, 'centre': [m], 'radius': [m], 'missed': int,
    'total': [s], 'dense': [s]}}.
    """
    scenario = load_scenario(scenario_path)
    world = World(scenario, seed=seed)
    rng = np.random.default_rng(seed)
    results = {name: {'times': {stage: [] for stage in STAGES}, 'centre': [], 'radius': [],
                      'missed': 0, 'total': [], 'dense': []} for name in CENTRE_ESTIMATORS}
    configs = {name: PerceptionConfig(centre_estimator=name) for name in CENTRE_ESTIMATORS}
    steps = max(1, round(every_s / PHYSICS_STEP_S))
    for _ in range(scans):
        for _ in range(steps):
            direction = np.asarray(scenario.uav.goal) - world.uav_state().position
            norm = np.linalg.norm(direction)
            world.step(SPEED_M_S * direction / norm if norm > 0 else None, PHYSICS_STEP_S)
        scan, truth = world.lidar_scan(), world.obstacles_truth()
        pose = Pose(scan.position, scan.orientation)
        reach = np.maximum(truth.radii, truth.heights / 2.0) + VIEW_MARGIN_M
        visible = in_view(scan.points @ pose.rotation().T + pose.position, truth.centers, reach)
        copies = int(np.ceil(DENSE_POINTS / max(len(scan.points), 1)))
        dense = np.tile(scan.points, (copies, 1))[:DENSE_POINTS]
        dense = dense + rng.normal(scale=DENSE_JITTER_M, size=dense.shape)
        for name, config in configs.items():
            result = results[name]
            for _ in range(repeats):
                start = time.perf_counter()
                found = detect(scan.points, pose, config)
                result['total'].append(time.perf_counter() - start)
                for stage in STAGES:
                    result['times'][stage].append(found.stats.stage_times_s[stage])
                start = time.perf_counter()
                detect(dense, pose, config)
                result['dense'].append(time.perf_counter() - start)
            for index in visible:
                offsets = np.linalg.norm(found.centres - truth.centers[index], axis=1)
                if offsets.size == 0 or offsets.min() > MATCH_DISTANCE_M:
                    result['missed'] += 1
                    continue
                best = int(np.argmin(offsets))
                result['centre'].append(offsets[best])
                result['radius'].append(found.radii[best] - truth.radii[index])
    return results


def main(argv: list[str] | None = None) -> None:
    """Print the benchmark table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument('--scenario', type=Path, default=SCENARIO)
    parser.add_argument('--scans', type=int, default=50)
    parser.add_argument('--repeats', type=int, default=2)
    parser.add_argument('--every-s', type=float, default=0.2)
    parser.add_argument('--seed', type=int, default=1)
    args = parser.parse_args(argv)
    results = run(args.scenario, args.scans, args.repeats, args.every_s, args.seed)
    print(f'{args.scenario.name}: {args.scans} scans x {args.repeats} repeats')
    for name, result in results.items():
        default = ' (default)' if name == PerceptionConfig().centre_estimator else ''
        stages = ', '.join(f'{stage} {1e3 * np.median(result["times"][stage]):.2f}'
                           for stage in STAGES)
        print(f'{name}{default}: median ms per stage: {stages}')
        print(f'  median scan {1e3 * np.median(result["total"]):.2f} ms, dense '
              f'{DENSE_POINTS} points {1e3 * np.median(result["dense"]):.2f} ms')
        centre, radius = np.array(result['centre']), np.abs(np.array(result['radius']))
        if centre.size:
            print(f'  centre error mean {centre.mean():.3f} m, p{PERCENTILE:.0f} '
                  f'{np.percentile(centre, PERCENTILE):.3f} m; radius error (estimate - truth) '
                  f'mean {np.mean(result["radius"]):+.3f} m, |error| p{PERCENTILE:.0f} '
                  f'{np.percentile(radius, PERCENTILE):.3f} m; {centre.size} in view, '
                  f'{result["missed"]} missed')


if __name__ == '__main__':
    main()
