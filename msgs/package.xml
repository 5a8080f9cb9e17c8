<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypenamespace="http://www.w3.org/2001/XMLSchema"?>
<!-- The project's own message types as a ROS 2 package, built from the same msg/*.msg files
     the Python code reads (mmpc.msgs.codec). Copy or symlink this folder into a ROS 2
     workspace's src/ and build it with colcon (package mmpc_msgs). -->
<package format="3">
  <name>mmpc_msgs</name>
  <version>0.1.0</version>
  <description>Messages of mmpc, the NMPC of a 10-DOF mobile manipulator: Command, RobotState, SolverStats.</description>
  <maintainer email="mmpc@example.invalid">mmpc</maintainer>
  <license>Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
