cmake_minimum_required(VERSION 3.16)
project(de_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

set(msg_files
  "msg/SampleBlock.msg"
  "msg/CapacitanceEstimate.msg"
  "msg/StrainEstimate.msg"
  "msg/Setpoint.msg"
  "msg/ActuatorCommand.msg"
  "msg/BenchTruth.msg"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
