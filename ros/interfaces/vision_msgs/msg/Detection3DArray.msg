# All 3D detections of one capture.
std_msgs/Header header
Detection3D[] detections
