"""ROS 2 bridge: the sim as camera and joint topics, the detector as a node, the pick as an action,
session recordings as ROS 2 bags (MCAP).

Optional: it needs the ``ros`` extra (``pip install -e '.[ros]'``, rclpy and the message wheels from PyPI)
and the interface packages that ``scripts/build_ros_interfaces.sh`` generates (``vision_msgs``,
``tf2_msgs``, ``pick_console_interfaces``). Importing this package needs neither; the modules that talk
ROS (``ros.sim_publisher``, ``ros.detect_node``, ``ros.pick_action``, ``ros.camera_cell``) import rclpy
and say what to install when it is missing (:func:`ros.require_ros`). ``ros.bag_export`` needs only
``rosbags`` (pure Python).

Layering: ros uses pipeline, perception's flat API, sim and recordings, like the console does; it never
imports the console (``console.cli`` calls into ``ros.cli``).
"""

from ros._require import INSTALL_HINT, RosUnavailable, missing_ros, require_ros, require_rosbags, ros_available

__all__ = ["INSTALL_HINT", "RosUnavailable", "missing_ros", "require_ros", "require_rosbags", "ros_available"]
