<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>fadm_control</name>
  <version>0.1.0</version>
  <description>FADM controller: the smooth Lyapunov feedback law of a fully actuated distributed manipulator, turning a pose estimate and a goal into per-cell steering angles and wheel rates; the operator tools (`fadm`), the launch files, and the experiment and hardware-in-the-loop runners.</description>
  <maintainer email="fadm@example.com">FADM developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>fadm_core</exec_depend>
  <!-- started, not imported: the launch files, `fadm bringup`, the experiment and HIL runners -->
  <exec_depend>fadm_sim</exec_depend>
  <exec_depend>fadm_drivers</exec_depend>
  <exec_depend>fadm_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-mcap</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
