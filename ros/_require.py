"""Say what to install when the ROS 2 side is missing, instead of an ImportError deep in a node."""

from __future__ import annotations

import importlib

INSTALL_HINT = (
    "install the ROS 2 extra: `.venv/bin/python -m pip install -e '.[ros]'`, then build the interface packages: "
    "`bash scripts/build_ros_interfaces.sh` (or run `bash scripts/setup.sh --dev`, which does both)"
)

# (module, what provides it): rclpy and the stock messages come from the extra's wheels; the rest from
# the build script.
_WHEEL_MODULES = (
    "rclpy", "rclpy.action", "sensor_msgs.msg", "geometry_msgs.msg", "std_msgs.msg", "visualization_msgs.msg",
    "trajectory_msgs.msg",
)
_BUILT_MODULES = (
    "vision_msgs.msg", "tf2_msgs.msg", "control_msgs.action", "pick_console_interfaces.action", "pick_console_interfaces.msg",
)


class RosUnavailable(RuntimeError):
    """The ROS 2 extra (or the interface packages built from it) is not installed; the message says how."""


def _first_missing(modules: tuple[str, ...]) -> tuple[str, str] | None:
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as exc:  # also a wheel whose native libraries do not load
            return name, str(exc)
    return None


def missing_ros(*, interfaces: bool = True) -> str | None:
    """None when rclpy (and, with ``interfaces``, our generated interface packages) import; else a message
    naming what is missing and how to install it."""
    missing = _first_missing(_WHEEL_MODULES)
    if missing is not None:
        return f"ROS 2 is not available ({missing[0]}: {missing[1]}); {INSTALL_HINT}"
    if interfaces:
        missing = _first_missing(_BUILT_MODULES)
        if missing is not None:
            return (
                f"the ROS 2 interface packages are not built ({missing[0]}: {missing[1]}); "
                "run `bash scripts/build_ros_interfaces.sh`"
            )
    return None


def ros_available(*, interfaces: bool = True) -> bool:
    return missing_ros(interfaces=interfaces) is None


def require_ros(*, interfaces: bool = True) -> None:
    """Raise :class:`RosUnavailable` with the install command when ROS 2 cannot be used here."""
    message = missing_ros(interfaces=interfaces)
    if message is not None:
        raise RosUnavailable(message)


def require_rosbags() -> None:
    """Raise :class:`RosUnavailable` when ``rosbags`` (bag export) is missing."""
    try:
        importlib.import_module("rosbags.rosbag2")
    except ImportError as exc:
        raise RosUnavailable(f"rosbags is not installed ({exc}); {INSTALL_HINT}") from exc
