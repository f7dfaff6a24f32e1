<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd"
  schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>koopman_nav</name>
  <version>0.1.0</version>
  <description>
    Koopman-operator prediction of moving obstacles and convex MPC for safe navigation of PX4
    quadrotors with a 3D LiDAR, after Bueno, Azarbahram, Farina and Fagiano, "Koopman-Based
    Dynamic Environment Prediction for Safe UAV Navigation".
  </description>

  <maintainer email="maintainers@koopman-nav.invalid">koopman_nav maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- ROS 2 runtime: the nodes under koopman_nav/nodes are the only rclpy users. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- ros2 launch koopman_nav simulation.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- /tf of the simulator (optional at run time: rclpy from PyPI has no tf2) -->
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <!-- Python dependencies, as rosdep keys from rosdistro's rosdep/python.yaml. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sklearn</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- open3d: rosdep has only the pip key python3-open3d-pip (it pip-installs "open3d"; the
       development lock uses the equivalent CPU-only wheel "open3d-cpu"). -->
  <exec_depend>python3-open3d-pip</exec_depend>
  <!-- osqp, daqp, cvxpy, pymavlink and mcap (MCAP recording and replay; mcap-ros2-support
       only for the tests' independent reader) have no usable rosdep key (python3-cvxpy-pip is
       only an end-of-life migration alias), so they are installed by pip:
         pip install osqp daqp cvxpy pymavlink mcap
       requirements.txt pins the tested versions. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
