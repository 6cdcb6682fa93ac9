<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_rosbag</name>
  <version>0.1.0</version>
  <description>rosbag2 bags of the DEA stack without the runner: the typestore with the units-bearing message definitions, the offered QoS, a segmented crash-tolerant writer, opening, reading as time series, replay, and recovery of a killed recording.</description>
  <!-- no maintainer address exists yet: the .invalid domain says so rather than invent one -->
  <maintainer email="maintainers@de-self-sensing.invalid">Dielectric Elastomer Self-Sensing Maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>de_interfaces</exec_depend>
  <exec_depend>de_node_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- *-pip keys: rosdep installs them with pip (docs/PACKAGING.md) -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
