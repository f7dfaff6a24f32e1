"""
ROS 2 node adapters for koopman_nav.

The modules here wrap the ROS-free core (:mod:`koopman_nav.prediction` and friends) in rclpy
nodes. Together with ``koopman_nav/ros_conversions.py``-style message-conversion modules, this
package is the only place that imports rclpy; everything else must stay importable without
ROS 2 (test/test_package.py checks that).
"""
