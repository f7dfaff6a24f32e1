"""The QoS profiles of koopman_nav's topics, named once (style anchor A1, principle 8)."""

from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy

SENSOR_QOS = qos_profile_sensor_data  # LiDAR clouds: best effort, keep last 5
STATE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # odometry, truth
COMMAND_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)  # /cmd_vel
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)  # /clock
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)  # latched state
