<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dualstage_bringup</name>
  <version>0.1.0</version>
  <description>bringup (the dualstage graph as processes, judged) and the composed graph.</description>
  <maintainer email="dualstage@example.com">dualstage developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>dualstage_common</exec_depend>
  <exec_depend>dualstage_governor</exec_depend>
  <exec_depend>dualstage_mpc</exec_depend>
  <exec_depend>dualstage_fine</exec_depend>
  <exec_depend>dualstage_sim</exec_depend>
  <exec_depend>dualstage_bag</exec_depend>
  <exec_depend>ament_index_python</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
