<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flex_estimator</name>
  <version>0.1.0</version>
  <description>State estimator of the flexible arm: the full state the controllers use (theta, q, alpha and rates) from encoders, strain gauges and accelerometers.</description>
  <maintainer email="flexarm@example.com">flexarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- rclpy, sensor_msgs, diagnostic_msgs, flex_msgs_util: the estimator node (sensors in,
       state_estimate out); the core imports none of them. -->
  <exec_depend>flex_msgs_util</exec_depend>
  <exec_depend>flex_plant_sim</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
