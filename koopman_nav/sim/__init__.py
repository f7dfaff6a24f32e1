"""
The simulated world that stands in for Gazebo + PX4 SITL (paper, Section V); no rclpy.

``load_scenario`` reads ``config/scenarios/*.yaml`` into a frozen :class:`Scenario`;
:class:`World` moves the obstacles, casts the LiDAR and flies the PX4-like UAV.
"""

from koopman_nav.sim.lidar import Lidar, Shapes
from koopman_nav.sim.motion_specs import (CircleMotion, Figure8Motion, LinearMotion, RandomMotion,
                                          StaticMotion, WaypointsMotion)
from koopman_nav.sim.scenario import (LidarSpec, load_scenario, ObstacleSpec, Scenario, UavSpec,
                                      WindSpec)
from koopman_nav.sim.uav import UavModel, UavSimConfig
from koopman_nav.sim.world import (LidarScan, MISSION_OUTCOMES, MissionStatus, ObstaclesTruth,
                                   UavState, World)

__all__ = [
    'CircleMotion', 'Figure8Motion', 'Lidar', 'LidarScan', 'LidarSpec', 'LinearMotion',
    'load_scenario', 'MISSION_OUTCOMES', 'MissionStatus', 'ObstaclesTruth', 'ObstacleSpec',
    'RandomMotion', 'Scenario', 'Shapes', 'StaticMotion', 'UavModel', 'UavSimConfig', 'UavSpec',
    'UavState', 'WaypointsMotion', 'WindSpec', 'World',
]
