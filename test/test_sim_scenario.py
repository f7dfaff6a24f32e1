"""Scenario files: the shipped scenarios load, and validation errors name the key path."""

import copy
from pathlib import Path

from koopman_nav.sim import LidarSpec, load_scenario, Scenario
import pytest
import yaml

SCENARIOS = Path(__file__).resolve().parent.parent / 'config' / 'scenarios'
BASE = {
    'name': 'probe', 'duration_s': 10.0, 'ts': 0.2,
    'uav': {'start': [0, 0, 2], 'goal': [10, 0, 2], 'radius': 0.3, 'goal_tolerance_m': 0.3},
    'obstacles': [
        {'shape': 'sphere', 'radius': 0.5,
         'motion': {'type': 'static', 'position': [5, 0, 2]}},
        {'shape': 'sphere', 'radius': 0.5, 'height': 1.8,
         'motion': {'type': 'linear', 'start': [5, 1, 2], 'velocity': [0, 1, 0]}},
        {'shape': 'cylinder', 'radius': 0.3, 'height': 1.8,
         'motion': {'type': 'circle', 'center': [5, 0, 0], 'radius': 2.0, 'speed': 1.0}},
    ],
}


def test_the_issue_scenarios_ship_and_load():
    names = {path.stem for path in SCENARIOS.glob('*.yaml')}
    assert {'paper_three_movers', 'single_circle', 'single_figure8', 'head_on', 'crowd_ten',
            'cylinder'} <= names
    scenarios = {path.stem: load_scenario(path) for path in SCENARIOS.glob('*.yaml')}
    paper = scenarios['paper_three_movers']
    assert len(paper.obstacles) == 3 and paper.lidar.range_m == 20.0
    assert paper.lidar.noise_std_m == 0.01 and paper.uav.goal == (20.0, 0.0, 2.0)
    assert scenarios['single_circle'].obstacles[0].motion.type == 'circle'
    assert scenarios['single_figure8'].obstacles[0].motion.type == 'figure8'
    assert len(scenarios['crowd_ten'].obstacles) == 10
    assert {o.motion.type for o in scenarios['crowd_ten'].obstacles} == {
        'static', 'linear', 'circle', 'figure8', 'waypoints', 'random'}
    assert any(o.shape == 'cylinder' for o in scenarios['cylinder'].obstacles)


def test_from_dict_mirrors_the_yaml():
    scenario = Scenario.from_dict(BASE)
    assert scenario.uav.start == (0.0, 0.0, 2.0)
    assert scenario.obstacles[0].motion.position == (5.0, 0.0, 2.0)
    assert scenario.obstacles[1].height is None  # ignored on spheres
    assert scenario.obstacles[2].motion.phase == 0.0
    assert scenario.lidar == LidarSpec() and scenario.seed is None
    with pytest.raises(AttributeError):
        scenario.name = 'other'


def _edited(edit):
    data = copy.deepcopy(BASE)
    edit(data)
    return data


@pytest.mark.parametrize('edit, message', [
    (lambda d: d['obstacles'][2]['motion'].update(radius=-1),
     'obstacles[2].motion.radius: expected a positive number, got -1'),
    (lambda d: d['obstacles'][0].update(shape='cube'), 'obstacles[0].shape: expected one of'),
    (lambda d: d['obstacles'][1]['motion'].update(type='spiral'), 'obstacles[1].motion.type'),
    (lambda d: d['obstacles'][2].pop('height'), 'obstacles[2].height: missing'),
    (lambda d: d['uav'].update(start=[0, 0]), 'uav.start: expected a list of 3 numbers'),
    (lambda d: d['uav'].pop('goal'), 'uav.goal: missing required key'),
    (lambda d: d.update(lidar={'range_m': 0}), 'lidar.range_m: expected a positive number'),
    (lambda d: d.update(lidar={'chanels': 16}), 'lidar.chanels: unknown key'),
    (lambda d: d.update(wind={'gust_std': -1}), 'wind.gust_std: expected a non-negative'),
    (lambda d: d['obstacles'][1]['motion'].update(bounds=[[0, 0, 0], [1, 1, 1]]),
     'obstacles[1].motion.start: [5.0, 1.0, 2.0] lies outside the bounds'),
    (lambda d: d.update(ts='fast'), "ts: expected a positive number, got 'fast'"),
    (lambda d: d['obstacles'][0]['motion'].update(position=[0, float('nan'), 0]),
     'obstacles[0].motion.position[1]: expected a finite number'),
])
def test_validation_errors_name_the_key_path(edit, message):
    with pytest.raises(ValueError) as error:
        Scenario.from_dict(_edited(edit))
    assert message in str(error.value)


def test_load_scenario_prefixes_the_file_and_applies_lidar_defaults(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text(yaml.safe_dump(_edited(lambda d: d['uav'].update(radius=0))))
    with pytest.raises(ValueError, match=r'bad\.yaml: uav\.radius: expected a positive'):
        load_scenario(path)
    good = tmp_path / 'good.yaml'
    good.write_text(yaml.safe_dump(_edited(lambda d: d.update(lidar={'channels': 4}))))
    scenario = load_scenario(good, lidar_defaults=LidarSpec(range_m=7.0))
    assert scenario.lidar.channels == 4 and scenario.lidar.range_m == 7.0


def test_the_parameter_file_equals_the_code_defaults():
    from dataclasses import asdict

    from koopman_nav.parameters import group, read_node_parameters
    from koopman_nav.sim import UavSimConfig

    parameters = read_node_parameters(SCENARIOS.parent / 'koopman_nav.yaml', 'simulator')
    assert group(parameters, 'uav') == asdict(UavSimConfig())
    lidar = group(parameters, 'lidar')
    lidar['vertical_fov_deg'] = tuple(lidar['vertical_fov_deg'])
    assert lidar == asdict(LidarSpec())
