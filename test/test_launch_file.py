"""
The launch file launch/simulation.launch.py, with stand-ins for the launch packages (not on PyPI).

Every argument is checked before any node is made, rviz2's absence stops it before any node,
and a good set of arguments gives the graph under its namespace. The real `ros2 launch` is
checked by hand (docs/deploy.md).
"""

import importlib.util
from pathlib import Path
import sys
import types

import pytest

LAUNCH_FILE = Path(__file__).resolve().parent.parent / 'launch' / 'simulation.launch.py'
REPO = LAUNCH_FILE.parent.parent


class Made:
    """Everything the launch file built, in order."""

    nodes: list = []


def _stand_ins(monkeypatch, installed=('koopman_nav',)):
    class PackageNotFoundError(KeyError):
        pass

    def share(name):
        if name not in installed:
            raise PackageNotFoundError(name)
        return str(REPO)  # the checkout has the share layout: config/, launch/

    class Action:
        def __init__(self, *args, **kwargs):
            self.args, self.kwargs = args, kwargs

    class Node(Action):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            Made.nodes.append(kwargs)

    class LaunchConfiguration:
        def __init__(self, name):
            self.name = name

        def perform(self, context):
            return context[self.name]

    modules = {
        'ament_index_python': types.ModuleType('ament_index_python'),
        'ament_index_python.packages': types.SimpleNamespace(
            get_package_share_directory=share, PackageNotFoundError=PackageNotFoundError),
        'launch': types.SimpleNamespace(LaunchDescription=Action),
        'launch.actions': types.SimpleNamespace(
            DeclareLaunchArgument=Action, EmitEvent=Action, OpaqueFunction=Action,
            RegisterEventHandler=Action, SetEnvironmentVariable=Action),
        'launch.event_handlers': types.SimpleNamespace(OnProcessExit=Action),
        'launch.events': types.SimpleNamespace(Shutdown=Action),
        'launch.substitutions': types.SimpleNamespace(LaunchConfiguration=LaunchConfiguration),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.SimpleNamespace(Node=Node),
    }
    for name, module in modules.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('simulation_launch', LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    Made.nodes = []
    return module


GOOD = {'scenario': '', 'lockstep': 'false', 'vehicle': 'sim', 'rviz': 'false',
        'namespace': '', 'exit_on_mission_end': 'false', 'params_file': '', 'seed': '-1'}


def test_good_arguments_give_the_graph_under_its_namespace(monkeypatch):
    launch = _stand_ins(monkeypatch)
    actions = launch._graph({**GOOD, 'vehicle': 'px4', 'namespace': '/uav1',
                             'exit_on_mission_end': 'true'})
    names = [node['name'] for node in Made.nodes]
    assert names == ['simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc',
                     'px4_bridge']
    assert all(node['namespace'] == '/uav1' for node in Made.nodes)
    assert all(node['remappings'] == [('/tf', 'tf'), ('/tf_static', 'tf_static')]
               for node in Made.nodes)  # one transform tree per namespace, as Nav2 does
    simulator = Made.nodes[0]['parameters'][1]
    assert simulator['vehicle'] == 'external' and simulator['exit_on_mission_end'] is True
    assert Made.nodes[4]['parameters'][1]['bridge.takeoff_altitude_m'] == 2.0
    assert len(actions) == 6  # the five nodes and the shutdown on the simulator's exit


@pytest.mark.parametrize('argument, value, message', [
    ('vehicle', 'foo', 'vehicle'), ('lockstep', '1', 'lockstep'), ('rviz', 'yes', 'rviz'),
    ('namespace', 'uav 1', 'namespace'), ('seed', '-5', 'seed'),
    ('scenario', '/no/such.yaml', 'scenario'), ('params_file', '/no/such.yaml', 'params_file'),
])
def test_a_bad_argument_is_an_error_naming_it_and_starts_nothing(monkeypatch, argument,
                                                                 value, message):
    launch = _stand_ins(monkeypatch)
    with pytest.raises(ValueError, match=message):
        launch._graph({**GOOD, argument: value})
    assert Made.nodes == []


def test_rviz_without_rviz2_stops_before_any_node(monkeypatch):
    launch = _stand_ins(monkeypatch, installed=('koopman_nav',))
    with pytest.raises(ValueError, match='rviz2 is not installed'):
        launch._graph({**GOOD, 'rviz': 'true'})
    assert Made.nodes == []
    launch = _stand_ins(monkeypatch, installed=('koopman_nav', 'rviz2'))
    launch._graph({**GOOD, 'rviz': 'true'})
    assert [node['name'] for node in Made.nodes][-1] == 'rviz2'


def test_dds_stays_on_loopback_in_a_domain_of_its_own_unless_set(monkeypatch):
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE', raising=False)
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    launch = _stand_ins(monkeypatch)
    settings = {action.args[0]: action.args[1] for action in launch._environment()}
    assert settings['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert 10 <= int(settings['ROS_DOMAIN_ID']) <= 99
    monkeypatch.setenv('ROS_DOMAIN_ID', '7')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    assert launch._environment() == []  # the user's choice stands
