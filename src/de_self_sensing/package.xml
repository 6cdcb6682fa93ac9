<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_self_sensing</name>
  <version>0.1.0</version>
  <description>Self-sensing estimators for DEAs: FFT impedance estimation with a polynomial sensing model, the EKF state and load estimator, and the DE material model they share.</description>
  <!-- no maintainer address exists yet: the .invalid domain says so rather than invent one -->
  <maintainer email="maintainers@de-self-sensing.invalid">Dielectric Elastomer Self-Sensing Maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>de_interfaces</exec_depend>
  <exec_depend>de_node_common</exec_depend>
  <exec_depend>de_models</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <!-- optional: numba (python3-numba) compiles the EKF; without it the lean filter runs -->
  <!-- *-pip keys: rosdep installs them with pip (docs/PACKAGING.md) -->
  <exec_depend>python3-filterpy-pip</exec_depend>

  <test_depend>ament_index_python</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
