<?xml version="1.0"?>
<package format="3">
  <name>tf2_msgs</name>
  <version>0.41.0</version>
  <description>
    The TFMessage type of tf2_msgs (the /tf and /tf_static topics) with the upstream name and field layout,
    for the sim publisher's camera transform. Built by scripts/build_ros_interfaces.sh.
  </description>
  <maintainer email="pick-console@example.com">pick-console</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
