"""
ROS 2 launch file for a Jazzy install: the simulated mission's node graph.

``ros2 launch koopman_nav simulation.launch.py [scenario:=FILE] [lockstep:=true|false]
[vehicle:=sim|px4] [rviz:=true|false] [namespace:=NS] [exit_on_mission_end:=true|false]
[params_file:=FILE] [seed:=N]`` starts the simulator, perception_module, obstacle_tracker and
koopman_mpc (and px4_bridge with ``vehicle:=px4``, the simulator then taking the UAV from
uav/odom) with the package's parameter file and the scenario's goal, all under ``namespace``,
and with ``rviz:=true`` RViz 2 with config/koopman_nav.rviz.

Every argument is checked before any node starts, and so is rviz2's presence: a bad value is
an error naming it, never a half-started graph. With ``exit_on_mission_end:=true`` the launch
shuts down when the simulator reports the mission's final outcome (it then exits). Unless
the caller set them, ROS_AUTOMATIC_DISCOVERY_RANGE is LOCALHOST and ROS_DOMAIN_ID a domain of
this launch's own, so a simulation never meets other graphs.
"""

import os
import re

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from koopman_nav.nodes.topics import TF_REMAPPINGS
from launch import LaunchDescription
from launch.actions import (DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler,
                            SetEnvironmentVariable)
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
import yaml

NODES = ('simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc')
PX4_NODE = 'px4_bridge'
DEFAULT_SCENARIO = 'paper_three_movers.yaml'
BOOLEANS = ('true', 'false')
VEHICLES = ('sim', 'px4')
NAMESPACE = re.compile(r'/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*')
FIRST_DOMAIN, DOMAIN_SPAN = 10, 90  # Fast DDS's default port layout allows domains <= 101


def _choice(context, name, choices):
    value = LaunchConfiguration(name).perform(context).strip().lower()
    if value not in choices:
        raise ValueError(f'{name}:={value!r}: expected one of {", ".join(choices)}')
    return value


def _file(context, name, default):
    path = LaunchConfiguration(name).perform(context).strip() or default
    if not os.path.isfile(path):
        raise ValueError(f'{name}:={path!r}: no such file')
    return path


def _environment():
    """LOCALHOST discovery and a domain of this launch's own, unless the caller chose them."""
    actions = []
    if 'ROS_AUTOMATIC_DISCOVERY_RANGE' not in os.environ:
        actions.append(SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'))
    if 'ROS_DOMAIN_ID' not in os.environ:
        actions.append(SetEnvironmentVariable(
            'ROS_DOMAIN_ID', str(os.getpid() % DOMAIN_SPAN + FIRST_DOMAIN)))
    return actions


def _graph(context):
    """Check every argument, then the nodes (nothing starts if a check fails)."""
    share = get_package_share_directory('koopman_nav')
    lockstep = _choice(context, 'lockstep', BOOLEANS) == 'true'
    vehicle = _choice(context, 'vehicle', VEHICLES)
    rviz = _choice(context, 'rviz', BOOLEANS) == 'true'
    exit_on_end = _choice(context, 'exit_on_mission_end', BOOLEANS) == 'true'
    namespace = LaunchConfiguration('namespace').perform(context).strip()
    if namespace and not NAMESPACE.fullmatch(namespace):
        raise ValueError(f'namespace:={namespace!r}: not a ROS namespace (e.g. /uav1)')
    seed_text = LaunchConfiguration('seed').perform(context).strip()
    if not re.fullmatch(r'-1|\d+', seed_text):
        raise ValueError(f'seed:={seed_text!r}: expected -1 (the scenario seed) or a number >= 0')
    parameters = _file(context, 'params_file', os.path.join(share, 'config', 'koopman_nav.yaml'))
    scenario = _file(context, 'scenario',
                     os.path.join(share, 'config', 'scenarios', DEFAULT_SCENARIO))
    if vehicle == 'px4' and lockstep:
        raise ValueError('lockstep:=true needs vehicle:=sim (PX4 runs in real time)')
    rviz_config = os.path.join(share, 'config', 'koopman_nav.rviz')
    if rviz:
        try:
            get_package_share_directory('rviz2')
        except PackageNotFoundError:
            raise ValueError('rviz:=true but rviz2 is not installed (apt install '
                             'ros-jazzy-rviz2); nothing was started') from None
    with open(scenario, encoding='utf-8') as stream:
        uav = yaml.safe_load(stream)['uav']
    goal = [float(c) for c in uav['goal']]
    start_z = float(uav['start'][2])

    names = NODES + ((PX4_NODE,) if vehicle == 'px4' else ())
    actions = []
    simulator = None
    for name in names:
        overrides = {'use_sim_time': lockstep}
        if name == 'simulator':
            overrides.update(scenario=scenario, lockstep=lockstep, seed=int(seed_text),
                             vehicle='external' if vehicle == 'px4' else 'sim',
                             exit_on_mission_end=exit_on_end)
        if name in ('koopman_mpc', PX4_NODE):
            overrides['goal'] = goal
        if name == PX4_NODE:
            overrides['bridge.takeoff_altitude_m'] = start_z
        node = Node(package='koopman_nav', executable=name, name=name, namespace=namespace,
                    output='screen', parameters=[parameters, overrides],
                    remappings=list(TF_REMAPPINGS))
        simulator = node if name == 'simulator' else simulator
        actions.append(node)
    if rviz:
        actions.append(Node(package='rviz2', executable='rviz2', name='rviz2',
                            namespace=namespace, output='screen',
                            arguments=['-d', rviz_config], remappings=list(TF_REMAPPINGS)))
    if exit_on_end:
        actions.append(RegisterEventHandler(OnProcessExit(
            target_action=simulator,
            on_exit=[EmitEvent(event=Shutdown(reason='the mission ended'))])))
    return actions


def generate_launch_description():
    """Return the mission's nodes, sharing one parameter file."""
    return LaunchDescription([
        *_environment(),
        DeclareLaunchArgument('scenario', default_value='',
                              description='scenario YAML; empty: the paper mission'),
        DeclareLaunchArgument('lockstep', default_value='false', choices=list(BOOLEANS),
                              description='advance the world only when a command arrived'),
        DeclareLaunchArgument('vehicle', default_value='sim', choices=list(VEHICLES),
                              description="'sim' (simulated UAV) or 'px4' (px4_bridge)"),
        DeclareLaunchArgument('rviz', default_value='false', choices=list(BOOLEANS),
                              description='start RViz 2 with config/koopman_nav.rviz'),
        DeclareLaunchArgument('namespace', default_value='',
                              description='namespace of the whole graph, e.g. /uav1'),
        DeclareLaunchArgument('exit_on_mission_end', default_value='false',
                              choices=list(BOOLEANS),
                              description='shut down when the mission reaches its outcome'),
        DeclareLaunchArgument('params_file', default_value='',
                              description='ROS 2 parameter file; empty: the installed one'),
        DeclareLaunchArgument('seed', default_value='-1',
                              description="seed of the world's random streams; -1: the "
                                          "scenario's"),
        OpaqueFunction(function=_graph),
    ])
