<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flex_bringup</name>
  <version>0.1.0</version>
  <description>Bringing the flexarm stack up: the three deployments (separate processes through the run script, composed, chained), the run script, the stack configuration, ROS domains, a run's folder and summary, and the Python API.</description>
  <maintainer email="flexarm@example.com">flexarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flex_msgs_util</exec_depend>
  <exec_depend>flex_plant_sim</exec_depend>
  <exec_depend>flex_trajectory</exec_depend>
  <exec_depend>flex_slow_nn</exec_depend>
  <exec_depend>flex_fast_hinf</exec_depend>
  <exec_depend>flex_estimator</exec_depend>
  <exec_depend>flex_chain</exec_depend>
  <exec_depend>flex_analysis</exec_depend>
  <exec_depend>flex_foxglove</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
