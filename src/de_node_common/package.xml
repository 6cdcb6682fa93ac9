<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_node_common</name>
  <version>0.1.0</version>
  <description>The node runtime shared by every DEA node package: main() and signal handling, parameter descriptors, diagnostics on /diagnostics, QoS by role, topic names, stamps and stamp guards.</description>
  <!-- no maintainer address exists yet: the .invalid domain says so rather than invent one -->
  <maintainer email="maintainers@de-self-sensing.invalid">Dielectric Elastomer Self-Sensing Maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>de_interfaces</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
