<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_bringup</name>
  <version>0.1.0</version>
  <description>The runner, the named scenarios, the analysis and bag tools, and the recorder, load_profile and sample_stream nodes of the DEA self-sensing stack.</description>
  <!-- no maintainer address exists yet: the .invalid domain says so rather than invent one -->
  <maintainer email="maintainers@de-self-sensing.invalid">Dielectric Elastomer Self-Sensing Maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>de_interfaces</exec_depend>
  <exec_depend>de_node_common</exec_depend>
  <exec_depend>de_models</exec_depend>
  <exec_depend>de_rosbag</exec_depend>
  <exec_depend>de_hw_sim</exec_depend>
  <exec_depend>de_self_sensing</exec_depend>
  <exec_depend>de_controllers</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- *-pip keys: rosdep installs them with pip (docs/PACKAGING.md) -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>builtin_interfaces</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-mcap-pip</test_depend>
  <test_depend>python3-mcap-ros2-support-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
