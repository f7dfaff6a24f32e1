"""
Random missions of the Monte Carlo benchmark, and its settings file.

Missions (:mod:`koopman_nav.bench.monte_carlo`): start and goal on a random heading, movers of
mixed motion laws that all cross the straight path and keep clear of both ends, each mission
validated by the scenario loader. Settings: config/monte_carlo.yaml.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
import math
from pathlib import Path
import statistics
from typing import Any

from koopman_nav.sim import Scenario, World
from koopman_nav.sim.faults import FaultSpec
import numpy as np
import yaml

REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = REPO_ROOT / 'config' / 'monte_carlo.yaml'


@dataclass(frozen=True)
class GeneratorConfig:
    """
    Ranges of the random missions: ``generator:`` of config/monte_carlo.yaml.

    The meaning and unit of every field are in that file. Pairs are (low, high).
    """

    distance_m: tuple[float, float] = (20.0, 30.0)
    start_xy_m: tuple[float, float] = (-5.0, 5.0)
    altitude_m: tuple[float, float] = (1.5, 3.0)
    movers: tuple[int, int] = (3, 10)
    mover_radius_m: tuple[float, float] = (0.3, 0.8)
    mover_speed_m_s: tuple[float, float] = (0.3, 2.0)
    laws: tuple[str, ...] = ('linear', 'circle', 'figure8', 'random', 'waypoints')
    crossing_fraction: tuple[float, float] = (0.2, 0.8)
    crossing_height_m: tuple[float, float] = (-0.5, 0.5)
    crossing_time_jitter_s: tuple[float, float] = (-2.0, 2.0)
    uav_nominal_speed_m_s: float = 1.6
    circle_radius_m: tuple[float, float] = (1.5, 4.0)
    figure8_half_extent_m: tuple[float, float] = (1.0, 3.0)
    linear_overshoot_s: tuple[float, float] = (3.0, 8.0)
    waypoint_leg_m: tuple[float, float] = (3.0, 8.0)
    random_box_half_m: tuple[float, float] = (3.0, 5.0)
    random_turn_rate_std: tuple[float, float] = (0.2, 0.8)
    keep_clear_m: float = 2.0
    path_margin_m: float = 0.3
    duration_per_metre_s: float = 2.0
    duration_extra_s: float = 10.0
    ts: float = 0.2
    uav_radius_m: float = 0.3
    goal_tolerance_m: float = 0.3
    check_step_s: float = 0.2
    max_redraws: int = 50

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, tuple) and f.name != 'laws':
                if len(value) != 2 or not value[0] <= value[1]:
                    raise ValueError(f'generator.{f.name}: expected [low, high] with low <= '
                                     f'high, got {list(value)}')
        unknown = set(self.laws) - {'linear', 'circle', 'figure8', 'random', 'waypoints'}
        if unknown or not self.laws:
            raise ValueError(f'generator.laws: unknown or no motion laws {sorted(unknown)}')


@dataclass(frozen=True)
class RunnerConfig:
    """
    Runner settings: ``runner:`` of config/monte_carlo.yaml.

    ``mission_timeout_s``: the hang limit [s] of one run; ``solver_time_limit_s``: the solver
    budget [s] of the benchmark's runs.
    """

    mission_timeout_s: float = 900.0
    solver_time_limit_s: float = 10.0


def read_bench_config(path: str | Path = DEFAULT_CONFIG
                      ) -> tuple[GeneratorConfig, RunnerConfig]:
    """
    Read the generator and runner settings of a config/monte_carlo.yaml file.

    Raises ValueError naming the key when one is wrong.
    """
    with open(path, encoding='utf-8') as stream:
        try:
            document = yaml.safe_load(stream) or {}
        except yaml.YAMLError as error:
            raise ValueError(f'{path}: not valid YAML ({error})') from None
    out = []
    for section, cls in (('generator', GeneratorConfig), ('runner', RunnerConfig)):
        data = document.get(section) or {}
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f'{path}: {section}.{unknown[0]}: unknown key')
        out.append(cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()}))
    return out[0], out[1]


def _uniform(rng: np.random.Generator, bounds: Sequence[float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _draw_mover(rng: np.random.Generator, config: GeneratorConfig, start: np.ndarray,
                goal: np.ndarray) -> dict[str, Any]:
    """One spherical mover timed to cross the start-goal line (a scenario obstacle mapping)."""
    line = goal - start
    distance = float(np.linalg.norm(line))
    fraction = _uniform(rng, config.crossing_fraction)
    crossing = start + fraction * line
    crossing[2] += _uniform(rng, config.crossing_height_m)
    t_cross = max(config.ts, fraction * distance / config.uav_nominal_speed_m_s
                  + _uniform(rng, config.crossing_time_jitter_s))
    radius = _uniform(rng, config.mover_radius_m)
    speed = _uniform(rng, config.mover_speed_m_s)
    law = config.laws[int(rng.integers(len(config.laws)))]
    heading = float(rng.uniform(-math.pi, math.pi))
    direction = np.array([math.cos(heading), math.sin(heading), 0.0])
    c = [float(v) for v in crossing]
    if law == 'linear':
        begin = crossing - speed * t_cross * direction
        end = crossing + speed * _uniform(rng, config.linear_overshoot_s) * direction
        low, high = np.minimum(begin, end), np.maximum(begin, end)
        motion = {'type': 'linear', 'start': [float(v) for v in begin],
                  'velocity': [float(v) for v in speed * direction],
                  'bounds': [[float(v) for v in low], [float(v) for v in high]]}
    elif law == 'circle':
        rho = _uniform(rng, config.circle_radius_m)
        centre = crossing - rho * direction  # the circle passes through the crossing
        sign = 1.0 if rng.random() < 0.5 else -1.0
        phase = heading - sign * speed / rho * t_cross
        motion = {'type': 'circle', 'center': [float(v) for v in centre], 'radius': rho,
                  'speed': sign * speed, 'phase': phase}
    elif law == 'figure8':
        a_m = _uniform(rng, config.figure8_half_extent_m)
        b_m = _uniform(rng, config.figure8_half_extent_m)
        period = 2.0 * math.pi * math.hypot(a_m, 2.0 * b_m) / speed  # speed at the centre
        motion = {'type': 'figure8', 'center': c, 'size': [a_m, b_m], 'period': period,
                  'phase': -2.0 * math.pi * t_cross / period}
    elif law == 'waypoints':
        first = crossing - speed * t_cross * direction
        turn = float(rng.uniform(-math.pi / 2, math.pi / 2))
        second_dir = np.array([math.cos(heading + turn), math.sin(heading + turn), 0.0])
        after = crossing + _uniform(rng, config.waypoint_leg_m) * direction
        last = after + _uniform(rng, config.waypoint_leg_m) * second_dir
        motion = {'type': 'waypoints', 'points': [[float(v) for v in p] for p in
                                                  (first, after, last)],
                  'speed': speed, 'loop': True}
    else:  # random: a walker in a box straddling the line at the crossing
        half = _uniform(rng, config.random_box_half_m)
        offset = (rng.uniform(-1.0, 1.0, 2) * half / 2.0).tolist() + [0.0]
        begin = crossing + np.array(offset)
        low = crossing - np.array([half, half, 0.0])
        high = crossing + np.array([half, half, 0.0])
        motion = {'type': 'random', 'start': [float(v) for v in begin], 'speed': speed,
                  'bounds': [[float(v) for v in low], [float(v) for v in high]],
                  'turn_rate_std': _uniform(rng, config.random_turn_rate_std)}
    return {'shape': 'sphere', 'radius': radius, 'motion': motion}


def _mover_ok(world: World, index: int, config: GeneratorConfig, start: np.ndarray,
              goal: np.ndarray, times: np.ndarray) -> bool:
    """Whether mover ``index`` crosses the start-goal line and keeps clear of both ends."""
    centres = world.obstacles_future(times)[index]  # (T, 3)
    radius = float(world.enclosing_radii()[index])
    line = goal - start
    along = np.clip((centres - start) @ line / float(line @ line), 0.0, 1.0)
    to_line = np.linalg.norm(centres - (start + along[:, None] * line), axis=1)
    crosses = bool(np.any(to_line <= radius + config.uav_radius_m + config.path_margin_m))
    clear = min(float(np.min(np.linalg.norm(centres - start, axis=1))),
                float(np.min(np.linalg.norm(centres - goal, axis=1)))) - radius
    return crosses and clear >= config.keep_clear_m + config.uav_radius_m


def generate_mission(seed: int, index: int, config: GeneratorConfig | None = None,
                     faults: FaultSpec | None = None) -> dict[str, Any]:
    """
    Draw mission ``index`` of ``seed``: a scenario document (what a scenario YAML holds).

    Validated by the loader; the same (seed, index, config) always gives the same mission.
    """
    config = config or GeneratorConfig()
    rng = np.random.default_rng([seed, index])
    distance = _uniform(rng, config.distance_m)
    heading = float(rng.uniform(-math.pi, math.pi))
    start = np.array([_uniform(rng, config.start_xy_m), _uniform(rng, config.start_xy_m),
                      _uniform(rng, config.altitude_m)])
    goal = start + distance * np.array([math.cos(heading), math.sin(heading), 0.0])
    goal[2] = _uniform(rng, config.altitude_m)
    count = int(rng.integers(config.movers[0], config.movers[1] + 1))
    duration = config.duration_per_metre_s * distance + config.duration_extra_s
    document: dict[str, Any] = {
        'name': f'mc_{seed}_{index}', 'duration_s': round(duration, 3), 'ts': config.ts,
        'seed': int(seed) * 100003 + int(index),  # the world's seed (random walkers, noise)
        'uav': {'start': [float(v) for v in start], 'goal': [float(v) for v in goal],
                'radius': config.uav_radius_m, 'goal_tolerance_m': config.goal_tolerance_m},
        'obstacles': [_draw_mover(rng, config, start, goal) for _ in range(count)]}
    if faults is not None and faults.any:
        document['faults'] = faults.to_dict()
    times = np.arange(0.0, duration + config.check_step_s, config.check_step_s)
    for mover in range(count):
        for _ in range(config.max_redraws):
            # Only the movers checked so far and this one: a later, unchecked draw may still
            # start on the UAV, which the loader (rightly) refuses.
            partial = {**_without_faults(document),
                       'obstacles': document['obstacles'][:mover + 1]}
            try:
                world = World(Scenario.from_dict(partial), seed=document['seed'])
            except ValueError:  # this draw starts inside the UAV, or another loader refusal
                world = None
            if world is not None and _mover_ok(world, mover, config, start, goal, times):
                break
            document['obstacles'][mover] = _draw_mover(rng, config, start, goal)
        else:
            raise RuntimeError(f'mission {index} of seed {seed}: mover {mover} still fails the '
                               f'crossing / keep-clear checks after {config.max_redraws} draws')
    Scenario.from_dict(document)  # the loader's validation of the final mission
    return document


def _without_faults(document: Mapping[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in document.items() if key != 'faults'}


def mission_features(document: Mapping[str, Any]) -> dict[str, Any]:
    """Return what the plots bin a mission by: mover count, fastest and mean mover speed [m/s]."""
    speeds = []
    for obstacle in document['obstacles']:
        motion = obstacle['motion']
        if motion['type'] == 'linear':
            speeds.append(float(np.linalg.norm(motion['velocity'])))
        elif motion['type'] == 'figure8':
            a_m, b_m = motion['size']
            speeds.append(2.0 * math.pi * math.hypot(a_m, 2.0 * b_m) / motion['period'])
        else:
            speeds.append(abs(float(motion['speed'])))
    return {'movers': len(speeds), 'max_speed_m_s': max(speeds) if speeds else 0.0,
            'mean_speed_m_s': statistics.fmean(speeds) if speeds else 0.0,
            'laws': [o['motion']['type'] for o in document['obstacles']]}
