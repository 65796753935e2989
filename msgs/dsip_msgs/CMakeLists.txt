cmake_minimum_required(VERSION 3.16)
project(dsip_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/VehicleState.msg"
  "msg/VehicleStateArray.msg"
  "msg/LaneShape.msg"
  "msg/EdgeLanes.msg"
  "msg/IntersectionMap.msg"
  "msg/TrajectoryPoint.msg"
  "msg/Trajectory.msg"
  "msg/Plan.msg"
  "msg/VehicleCommand.msg"
  "msg/VehicleCommandArray.msg"
  "msg/PlannerStatus.msg"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
