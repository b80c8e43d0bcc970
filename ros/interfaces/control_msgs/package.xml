<?xml version="1.0"?>
<package format="3">
  <name>control_msgs</name>
  <version>6.8.0</version>
  <description>
    The subset of control_msgs 6.8.0 (ros-controls/control_msgs master, the kilted and rolling release) that
    pick-console's arm interface speaks: the FollowJointTrajectory and GripperCommand actions and the
    messages inside them (JointTolerance, JointComponentTolerance, GripperCommand), with the upstream
    definition texts byte for byte, so that stock ros2_control controllers and clients talk to it. Built
    from these definitions by scripts/build_ros_interfaces.sh.
  </description>
  <maintainer email="pick-console@example.com">pick-console</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>action_msgs</depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>trajectory_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
