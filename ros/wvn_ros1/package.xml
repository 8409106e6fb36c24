<?xml version="1.0"?>
<package format="2">
  <name>wvn_ros1</name>
  <version>0.1.0</version>
  <description>Launch files for `wvn ros1`, the live runtime of wvn-plugins behind a ROS 1 node (docs/ros.md).</description>
  <maintainer email="wvn@example.org">wvn-plugins</maintainer>
  <license>MIT</license>
  <buildtool_depend>catkin</buildtool_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
</package>
