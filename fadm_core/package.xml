<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fadm_core</name>
  <version>0.1.0</version>
  <description>FADM core, below the controller, the simulator and the drivers: the one parameter loader and the shared model of cells, object and actuator limits, the cell actuator model, SE(2) helpers, message codecs, the ROS node runtime, RViz markers, the process launcher and the tools' probe node.</description>
  <maintainer email="fadm@example.com">FADM developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fadm_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
