# The detection node's throughput, published about once a second.
std_msgs/Header header
# Frames processed per second over the last window.
float64 fps
# Image stamp -> detections published, milliseconds (median and last over the window).
float64 latency_ms_median
float64 latency_ms_last
# Counters since the node started.
uint64 frames_received
uint64 frames_processed
# Frames that arrived while another was being processed and were replaced by a newer one.
uint64 frames_dropped
# Frames refused as bad input (no camera info, size mismatch, no valid depth) or skipped (empty query).
uint64 frames_rejected
string query
