<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdcr_testing</name>
  <version>0.1.0</version>
  <description>Test helpers of the TDCR packages (a test dependency only): ROS graphs on an isolated domain, graph observers, mocap streams, a tiny exported model, training episodes, the hypothesis profiles.</description>
  <maintainer email="maintainers@tdcr-control.org">TDCR control maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>tdcr_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-pytest</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- The helpers also import tdcr_core, tdcr_sim, tdcr_controller, tdcr_training and tdcr_bringup
       (constants, the tiny model, training episodes, the graph descriptions). They are not
       declared: every package
       test-depends on tdcr_testing, so declaring them would be a dependency cycle; tests run on the
       built workspace (colcon build, then colcon test). -->
  <!-- Python packages without rosdep keys (torch, mujoco, hypothesis, rosbags) are pinned in requirements.txt. -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
