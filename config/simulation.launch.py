"""ROS 2 launch file for a real Jazzy install: the simulated mission's node graph.

``ros2 launch koopman_nav simulation.launch.py [scenario:=FILE] [lockstep:=true]
[vehicle:=sim|px4] [rviz:=true]`` starts the simulator, perception_module, obstacle_tracker
and koopman_mpc (and px4_bridge with ``vehicle:=px4``, the simulator then taking the UAV from
/uav/odom) with the package's parameter file (share/koopman_nav/config/koopman_nav.yaml) and
the scenario's goal, and with ``rviz:=true`` RViz 2 with config/koopman_nav.rviz.
The launch packages are not on PyPI, so this file is only compiled by the test suite here;
``python -m koopman_nav.launch`` starts the same processes where ``ros2 launch`` is missing.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node
import yaml

NODES = ('simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc')
PX4_NODE = 'px4_bridge'
DEFAULT_SCENARIO = 'paper_three_movers.yaml'


def _nodes(context):
    """The nodes, with the scenario's goal given to the planner (and the bridge)."""
    share = get_package_share_directory('koopman_nav')
    parameters = os.path.join(share, 'config', 'koopman_nav.yaml')
    scenario = (LaunchConfiguration('scenario').perform(context)
                or os.path.join(share, 'config', 'scenarios', DEFAULT_SCENARIO))
    lockstep = LaunchConfiguration('lockstep').perform(context).lower() == 'true'
    vehicle = LaunchConfiguration('vehicle').perform(context)
    with open(scenario, encoding='utf-8') as stream:
        goal = [float(c) for c in yaml.safe_load(stream)['uav']['goal']]
    names = NODES + ((PX4_NODE,) if vehicle == 'px4' else ())
    nodes = []
    for name in names:
        overrides = {'use_sim_time': lockstep}
        if name == 'simulator':
            overrides.update(scenario=scenario, lockstep=lockstep,
                             vehicle='external' if vehicle == 'px4' else 'sim')
        if name in ('koopman_mpc', PX4_NODE):
            overrides['goal'] = goal
        nodes.append(Node(package='koopman_nav', executable=name, name=name, output='screen',
                          parameters=[parameters, overrides]))
    return nodes


def generate_launch_description():
    """The mission's nodes, sharing one parameter file."""
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='',
                              description='scenario YAML; empty: the paper mission'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='advance the world only when a command arrived'),
        DeclareLaunchArgument('vehicle', default_value='sim',
                              description="'sim' (simulated UAV) or 'px4' (px4_bridge)"),
        DeclareLaunchArgument('rviz', default_value='false',
                              description='start RViz 2 with config/koopman_nav.rviz'),
        OpaqueFunction(function=_nodes),
        Node(package='rviz2', executable='rviz2', name='rviz2', output='screen',
             arguments=['-d', os.path.join(get_package_share_directory('koopman_nav'),
                                           'config', 'koopman_nav.rviz')],
             condition=IfCondition(LaunchConfiguration('rviz'))),
    ])
