# A pixel position and a rotation in radians (counter-clockwise positive).
vision_msgs/Point2D position
float64 theta
