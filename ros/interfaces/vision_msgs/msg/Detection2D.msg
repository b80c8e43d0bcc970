# One 2D detection; its header matches the image it was found in.
std_msgs/Header header
ObjectHypothesisWithPose[] results
BoundingBox2D bbox
# Stable across messages for the same object; may be empty.
string id
