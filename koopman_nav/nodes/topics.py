"""
The graph's topic names, in one place.

They are relative, so a namespace (``ros2 run ... --ros-args -r __ns:=/uav1``, the launch file's
``namespace:=``, the launcher's ``--namespace``) moves the whole graph, and two vehicles can
fly side by side. tf2_ros publishes and listens on the global ``/tf`` and ``/tf_static``;
every node runs with :data:`TF_REMAPPINGS` (as Nav2's namespaced bringup does), so a
namespace moves the transform tree too, one tree per vehicle, and without one they stay
``/tf`` and ``/tf_static``. Global by ROS convention, and so outside a namespace: ``/clock``
(what use_sim_time listens to), ``/rosout`` and ``/parameter_events``.
"""

LIDAR_POINTS = 'lidar/points'          # sensor_msgs/PointCloud2, the LiDAR frame
UAV_ODOM = 'uav/odom'                  # nav_msgs/Odometry, map -> base_link
CMD_VEL = 'cmd_vel'                    # geometry_msgs/Twist, the velocity reference in map
GOAL_POSE = 'goal_pose'                # geometry_msgs/PoseStamped, the goal in map
DETECTIONS = 'obstacles/detections'    # sensor_msgs/PointCloud2 x y z radius, map
TRACKS = 'obstacles/tracks'            # sensor_msgs/PointCloud2 of tracks, map
TRACK_MARKERS = 'obstacles/markers'    # visualization_msgs/MarkerArray
PLAN = 'koopman_mpc/plan'              # nav_msgs/Path, the planned positions
PLAN_MARKERS = 'koopman_mpc/markers'   # visualization_msgs/MarkerArray
SIM_OBSTACLES = 'sim/obstacles'        # sensor_msgs/PointCloud2, the simulator's ground truth
SIM_MISSION = 'sim/mission'            # std_msgs/String JSON, latched
BRIDGE_STATE = 'px4_bridge/state'      # std_msgs/String, latched
BRIDGE_FAILURE = 'px4_bridge/failure'  # std_msgs/String, latched
DIAGNOSTICS = 'diagnostics'            # diagnostic_msgs/DiagnosticArray, cycle times
CLOCK = '/clock'                       # rosgraph_msgs/Clock (global: use_sim_time)
TF = 'tf'                              # tf2_msgs/TFMessage, map -> base_link
TF_STATIC = 'tf_static'                # tf2_msgs/TFMessage, latched: base_link -> lidar
# The remappings every node (and RViz) is started with: (from, to) for ``-r from:=to``.
TF_REMAPPINGS = (('/tf', TF), ('/tf_static', TF_STATIC))

# The marker namespace of koopman_mpc's predicted paths on PLAN_MARKERS (the launcher's record
# and the replay pick them out by it).
PREDICTIONS_NAMESPACE = 'predictions'
