# An oriented 3D box: centre pose and full side lengths, metres.
geometry_msgs/Pose center
geometry_msgs/Vector3 size
