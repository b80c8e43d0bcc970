<?xml version="1.0"?>
<package format="3">
  <name>vision_msgs</name>
  <version>4.1.1</version>
  <description>
    The subset of vision_msgs 4.1.1 that pick-console publishes (Detection2DArray, Detection3DArray and the
    types inside them), with the upstream type names and field layouts, so that stock ROS 2 tools and
    subscribers receive them. Built from these definitions by scripts/build_ros_interfaces.sh.
  </description>
  <maintainer email="pick-console@example.com">pick-console</maintainer>
  <license>Apache License 2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
