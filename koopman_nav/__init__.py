"""
The koopman_nav package: Koopman-operator obstacle prediction and convex MPC for UAV navigation.

Predicts the motion of moving obstacles seen by a 3D LiDAR with a Koopman-operator model and
plans with a convex MPC for PX4 quadrotors, after Bueno, Azarbahram, Farina and Fagiano,
"Koopman-Based Dynamic Environment Prediction for Safe UAV Navigation".

The core (prediction, benchmarks) is plain numpy/scipy and never imports rclpy; the ROS 2
adapters live in :mod:`koopman_nav.nodes`.
"""

__version__ = '0.1.0'
