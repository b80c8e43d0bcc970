# A class hypothesis with the pose of a reference point on the object (frame from the parent header).
ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
