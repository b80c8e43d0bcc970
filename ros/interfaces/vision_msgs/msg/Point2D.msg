# A point in pixel coordinates (x right, y down: the sensor_msgs/Image convention).
float64 x
float64 y
