"""
MAVLink link to PX4 (issue 7): frames, protocol, the offboard bridge and a test vehicle.

No rclpy here: :class:`MavlinkBridge` is driven by explicit time steps, and the px4_bridge node
(:mod:`koopman_nav.nodes.px4_bridge_node`) only adapts it to ROS topics.
"""

from koopman_nav.mavlink.bridge import BridgeState, MavlinkBridge, UavState
from koopman_nav.mavlink.config import BridgeConfig

__all__ = ['BridgeConfig', 'BridgeState', 'MavlinkBridge', 'UavState']
