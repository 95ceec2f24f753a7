<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdcr_core</name>
  <version>0.1.0</version>
  <description>The shared contract of the TDCR stack, without rclpy nodes: constants and observation layout, topic names and QoS, the zero-net-extension constraint, the one-tick rule, message conversions, parameter schemas, PCC kinematics, trajectories, model artifacts and the bag format.</description>
  <maintainer email="maintainers@tdcr-control.org">TDCR control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tdcr_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- Python packages without rosdep keys (torch, mujoco, pymodbus, rosbags) are pinned in requirements.txt. -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>tdcr_testing</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
