<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>unicontact_bringup</name>
  <version>0.1.0</version>
  <description>Launch files and parameter files of the UniContact node graph.</description>
  <maintainer email="dev@unicontact.dev">UniContact developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>unicontact_perception</exec_depend>
  <exec_depend>unicontact_planner</exec_depend>
  <exec_depend>unicontact_control</exec_depend>
  <exec_depend>unicontact_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- mcap, mcap-ros2-support: pip (ros_ws/requirements.txt) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
