cmake_minimum_required(VERSION 3.16)
project(agv_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(nav_msgs REQUIRED)
find_package(action_msgs REQUIRED)

include("${CMAKE_CURRENT_SOURCE_DIR}/../cmake/drop_missing_include_dirs.cmake")
drop_missing_include_dirs(nav_msgs geometry_msgs std_msgs builtin_interfaces action_msgs
                          unique_identifier_msgs service_msgs)

rosidl_generate_interfaces(${PROJECT_NAME}
  "action/FollowPath.action"
  DEPENDENCIES geometry_msgs nav_msgs action_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
