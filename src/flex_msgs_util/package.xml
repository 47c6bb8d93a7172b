<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flex_msgs_util</name>
  <version>0.1.0</version>
  <description>Message packing helpers, MCAP recording, torque summer and recorder nodes, closed-loop runner and the flexarm command line.</description>
  <maintainer email="flexarm@example.com">flexarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- mcap, mcap-ros2-support and rosbags have no rosdep keys; they come from requirements.txt (pip). -->
  <!-- The node packages depend on this one (message helpers, node plumbing), so it cannot
       declare them back (colcon rejects cycles). Its experiment tools (flexarm, closed_loop,
       report) import every package of the workspace, which is built and installed whole. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
