# A batch of transforms (the /tf and /tf_static topic type).
geometry_msgs/TransformStamped[] transforms
