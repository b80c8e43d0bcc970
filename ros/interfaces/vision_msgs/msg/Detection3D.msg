# One 3D detection; its header matches the source data.
std_msgs/Header header
ObjectHypothesisWithPose[] results
BoundingBox3D bbox
# Stable across messages for the same object; may be empty.
string id
