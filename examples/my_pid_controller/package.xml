<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>my_pid_controller</name>
  <version>0.1.0</version>
  <description>Example of a user's node for the ehra_ros rig: a PID position controller with sensor-fault
    compensation from the FDI flag (and a residual-threshold FDI), written only against the rig's
    documented topic contract (no ehra_ros import).</description>
  <maintainer email="ehra_ros@example.com">ehra_ros developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
