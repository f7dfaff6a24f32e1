"""ROS 2 launch file for a real Jazzy install: the simulated mission's node graph.

``ros2 launch koopman_nav simulation.launch.py [scenario:=FILE] [lockstep:=true]`` starts the
simulator, perception_module, obstacle_tracker and koopman_mpc with the package's parameter
file (share/koopman_nav/config/koopman_nav.yaml). The launch packages are not on PyPI, so this
file is only compiled by the test suite here; ``python -m koopman_nav.launch`` (next release)
is the stand-in for environments without ``ros2 launch``.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

NODES = ('simulator', 'perception_module', 'obstacle_tracker', 'koopman_mpc')


def generate_launch_description():
    """The four nodes of the simulated mission, sharing one parameter file."""
    share = get_package_share_directory('koopman_nav')
    parameters = os.path.join(share, 'config', 'koopman_nav.yaml')
    scenario = LaunchConfiguration('scenario')
    lockstep = LaunchConfiguration('lockstep')
    nodes = []
    for name in NODES:
        overrides = [parameters]
        if name == 'simulator':
            overrides.append({'scenario': scenario, 'lockstep': lockstep})
        nodes.append(Node(package='koopman_nav', executable=name, name=name, output='screen',
                          parameters=overrides))
    return LaunchDescription([
        DeclareLaunchArgument('scenario', default_value='',
                              description='scenario YAML; empty: the paper mission'),
        DeclareLaunchArgument('lockstep', default_value='false',
                              description='advance the world only when a command arrived'),
        *nodes,
    ])
