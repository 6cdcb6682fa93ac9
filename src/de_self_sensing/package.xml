<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>de_self_sensing</name>
  <version>0.1.0</version>
  <description>Self-sensing estimators for DEAs: FFT impedance estimation with a polynomial sensing model, the EKF state and load estimator, and the DE material model they share.</description>
  <maintainer email="maintainers@de-self-sensing.invalid">DE self-sensing maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>de_interfaces</exec_depend>
  <exec_depend>de_node_common</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
