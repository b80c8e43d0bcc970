<?xml version="1.0"?>
<package format="3">
  <name>pick_console_interfaces</name>
  <version>0.1.0</version>
  <description>pick-console's own ROS 2 interfaces: the Pick action and the detection node's stats.</description>
  <maintainer email="pick-console@example.com">pick-console</maintainer>
  <license>MIT</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>action_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
