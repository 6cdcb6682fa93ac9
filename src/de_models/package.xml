<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_models</name>
  <version>0.1.0</version>
  <description>The physics of both papers, each equation once and ROS-free: the stack's Table 1 and material law, its integration and the flyback's packets, the tube's mechanics; numba-compilable helpers for the kernels.</description>
  <!-- no maintainer address exists yet: the .invalid domain says so rather than invent one -->
  <maintainer email="maintainers@de-self-sensing.invalid">Dielectric Elastomer Self-Sensing Maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>de_node_common</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
