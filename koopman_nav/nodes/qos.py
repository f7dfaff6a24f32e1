"""The QoS profiles of koopman_nav's topics, named once (style anchor A1, principle 8)."""

from koopman_nav.recording import RECORD_DEPTH
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

SENSOR_QOS = qos_profile_sensor_data  # LiDAR clouds: best effort, keep last 5
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # odometry, truth
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # /cmd_vel
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)  # /clock
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # latched state

# Odometry as perception_module and obstacle_tracker read it: a subscription as deep as their
# PoseBuffer (why: docs/design/nodes.md, "The pose buffer").
POSE_BUFFER = 200  # [-] odometry messages a node keeps to look up a cloud's pose (4 s at 50 Hz)
POSE_QOS = QoSProfile(depth=POSE_BUFFER, reliability=ReliabilityPolicy.RELIABLE)
# /clock as StampWallClock reads it: every instant (rclpy's own time source keeps only the
# newest), so that a burst of periods loses none of their wall times.
CLOCK_KEPT_QOS = QoSProfile(depth=16, reliability=ReliabilityPolicy.RELIABLE)

# The launcher's MCAP recording subscriptions (koopman_nav.nodes.mcap_io), deep for the bursts
# of lockstep: latched topics with a transient-local subscription (every report is kept; the
# latched publisher keeps its last one for late joiners), sensor data best effort, the rest
# reliable.
RECORD_LATCHED_QOS = QoSProfile(depth=RECORD_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
RECORD_BEST_EFFORT_QOS = QoSProfile(depth=RECORD_DEPTH,
                                    reliability=ReliabilityPolicy.BEST_EFFORT)
RECORD_RELIABLE_QOS = QoSProfile(depth=RECORD_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
