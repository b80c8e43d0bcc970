"""Topic, frame and action names shared by the nodes, the camera cell and the bag export.

Node topics are relative (so a namespace or a remapping moves them); bags use the absolute form.
Conventions: the world frame is +Z up, metres (as everywhere in the project); the camera frame is the
OpenCV optical frame (x right, y down, z forward), the ROS ``*_optical_frame`` convention. Depth is
registered to the colour image: one CameraInfo serves both.
"""

from __future__ import annotations

WORLD_FRAME = "world"
CAMERA_FRAME = "camera_color_optical_frame"

# Camera and arm (pick-console ros-sim)
RGB_TOPIC = "camera/color/image_raw"
DEPTH_TOPIC = "camera/aligned_depth_to_color/image_raw"
CAMERA_INFO_TOPIC = "camera/color/camera_info"
CAMERA_POSE_TOPIC = "camera/pose"
JOINT_STATES_TOPIC = "joint_states"
TF_TOPIC = "tf"
TF_STATIC_TOPIC = "tf_static"
FIXTURES_TOPIC = "cell/fixtures"
"""visualization_msgs/MarkerArray, transient local: namespace ``fixture`` holds the world-frame boxes
perception masks out (robot links, tray walls), namespace ``region`` the boxes queries can name,
namespace ``solid`` the table and tray as the solid boxes motion keeps clear of (``kind:name``)."""
SCENE_TOPIC = "cell/scene"
"""std_msgs/String (JSON, transient local): the sim scene's seed and size, so a console on the stream
can check that its own arm sim is the same scene."""

# Detection node (pick-console ros-detect)
QUERY_TOPIC = "detect/query"
DETECTIONS_TOPIC = "detect/detections"
DETECTIONS_3D_TOPIC = "detect/detections_3d"
OBJECTS_TOPIC = "detect/objects"
MARKERS_TOPIC = "detect/markers"
STATS_TOPIC = "detect/stats"

# Pick action (served by pick-console ros-sim)
PICK_ACTION = "pick"

FIXTURE_NAMESPACE = "fixture"
REGION_NAMESPACE = "region"
SOLID_NAMESPACE = "solid"


def absolute(topic: str) -> str:
    """'camera/color/image_raw' -> '/camera/color/image_raw' (the form bags and `ros2 topic` show)."""
    return topic if topic.startswith("/") else "/" + topic
