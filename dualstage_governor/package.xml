<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dualstage_governor</name>
  <version>0.1.0</version>
  <description>Reference governor (Problem 1): bang-bang profiles, FIR coarse reference, feasibility and slowdown.</description>
  <maintainer email="dualstage@example.com">dualstage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>dualstage_msgs</exec_depend>
  <exec_depend>dualstage_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-ortools-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
