cmake_minimum_required(VERSION 3.16)
project(dualstage_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/FineReference.msg"
  "msg/CoarseReference.msg"
  "msg/CoarseCommand.msg"
  "msg/FineCommand.msg"
  "msg/StageState.msg"
  "msg/GovernorEvent.msg"
  "msg/TargetArrival.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
