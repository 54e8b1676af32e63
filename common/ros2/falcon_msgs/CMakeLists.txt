cmake_minimum_required(VERSION 3.8)
project(falcon_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ArmJointCommand.msg"
  "msg/ArmState.msg"
  "msg/ArmTarget.msg"
  "msg/BaseCommand.msg"
  "msg/BaseState.msg"
  "msg/ClockTick.msg"
  "msg/EStop.msg"
  "msg/EpisodeControl.msg"
  "msg/Latent.msg"
  "msg/LegJointCommand.msg"
  "msg/OperatorEvent.msg"
  "msg/OperatorInput.msg"
  "msg/SideStatus.msg"
  "msg/StageResult.msg"
  DEPENDENCIES geometry_msgs
)

ament_package()
