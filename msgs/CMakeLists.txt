# The project's own message types as a ROS 2 package (mmpc_msgs), from the msg/*.msg files
# the Python code reads. Not built here (no ROS 2 on the development machine); a test checks
# that this list names every msg/*.msg file and the dependencies package.xml declares.
cmake_minimum_required(VERSION 3.8)
project(mmpc_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Command.msg"
  "msg/RobotState.msg"
  "msg/SolverStats.msg"
  DEPENDENCIES builtin_interfaces std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
