cmake_minimum_required(VERSION 3.8)
project(ros2_pilco_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(action_msgs REQUIRED)

set(msg_files
  "msg/NamedArray.msg"
  "msg/Policy.msg"
  "msg/GPModel.msg"
  "msg/TrackerStatus.msg"
  "msg/LearnerStatus.msg"
)
set(srv_files
  "srv/Retrain.srv"
  "srv/ResetEpisode.srv"
)
set(action_files
  "action/Relearn.action"
)

rosidl_generate_interfaces(${PROJECT_NAME}
  ${msg_files}
  ${srv_files}
  ${action_files}
  DEPENDENCIES builtin_interfaces std_msgs action_msgs
)

# Building against the PyPI ROS 2 wheels (not /opt/ros): their exported CMake
# targets carry include paths of the machine they were built on. Rewrite them
# (nothing to rewrite, and nothing done, on an apt install).
option(ROS2_PILCO_FIX_WHEEL_INCLUDES "rewrite the build-machine include paths of the PyPI ROS 2 wheels" ON)
if(ROS2_PILCO_FIX_WHEEL_INCLUDES)
  include(cmake/fix_wheel_includes.cmake)
  ros2_pilco_fix_wheel_includes()
endif()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
