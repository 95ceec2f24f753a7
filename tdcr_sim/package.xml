<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdcr_sim</name>
  <version>0.1.0</version>
  <description>The simulated TDCR: MuJoCo plant, simulated motion capture, PLC simulator (Modbus/TCP) and the plant's evidence plots.</description>
  <maintainer email="maintainers@tdcr-control.org">TDCR control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tdcr_core</exec_depend>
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
