<?xml version="1.0"?>
<package format="3">
  <name>scenepolicy_ros2</name>
  <version>0.2.0</version>
  <description>ROS 2 bridge to the scenepolicy service: camera frames in, in-place turns through Nav2 Spin, scene labels (vision_msgs), the labelled topological map (RViz markers) and diagnostics out.</description>
  <!-- catkin_pkg (what colcon and ament read this file with) requires an address with a domain -->
  <maintainer email="scenepolicy@example.org">scenepolicy</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosidl_runtime_py</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>nav2_msgs</exec_depend>
  <exec_depend>vision_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>diagnostic_updater</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- raw sensor_msgs/Image frames are encoded to JPEG with Pillow (no cv_bridge) -->
  <exec_depend>python3-pil</exec_depend>
  <!-- the SDK's dependencies (rosdep keys). The SDK needs pydantic >= 2.5 and httpx >= 0.25, newer
       than Ubuntu 22.04/24.04 ship: README.md installs them into a virtual environment over ROS's Python. -->
  <exec_depend version_gte="0.25">python3-httpx</exec_depend>
  <exec_depend version_gte="2.5">python3-pydantic</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
