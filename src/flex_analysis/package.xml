<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>flex_analysis</name>
  <version>0.1.0</version>
  <description>The analysis of runs, without ROS: metrics, the paper's claims, figures, compare, sweep, the study and its job runner; bags read back as Samples.</description>
  <maintainer email="flexarm@example.com">flexarm maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>flex_msgs_util</exec_depend>
  <exec_depend>flex_plant_sim</exec_depend>
  <exec_depend>flex_trajectory</exec_depend>
  <exec_depend>flex_slow_nn</exec_depend>
  <exec_depend>flex_fast_hinf</exec_depend>
  <exec_depend>flex_estimator</exec_depend>
  <exec_depend>flex_chain</exec_depend>
  <!-- the ROS side (recording, animate) decodes bags with these message types -->
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
