# A 2D box in pixels, possibly rotated about its centre.
vision_msgs/Pose2D center
# Full side lengths in pixels.
float64 size_x
float64 size_y
