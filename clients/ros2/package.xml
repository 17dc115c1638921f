<?xml version="1.0"?>
<package format="3">
  <name>scenepolicy_ros2</name>
  <version>0.1.0</version>
  <description>ROS 2 bridge to the scenepolicy service: camera frames in, in-place turns through Nav2 Spin, scene labels out.</description>
  <maintainer email="scenepolicy@localhost">scenepolicy</maintainer>
  <license>MIT</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>nav2_msgs</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
