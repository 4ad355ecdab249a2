<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fadm_sim</name>
  <version>0.1.0</version>
  <description>FADM kinematic simulator: rigid object on frictional wheel contacts moved by the power dissipation principle, cell actuator and camera models, with the same topic interface as the serial driver.</description>
  <maintainer email="fadm@example.com">FADM developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fadm_core</exec_depend>
  <exec_depend>fadm_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
