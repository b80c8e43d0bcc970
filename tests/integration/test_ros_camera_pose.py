"""A calibration's camera pose on ROS 2: ``ros-camera-pose FILE`` latches it on ``/tf_static``, and
``ros-sim --camera-pose FILE`` publishes it in place of the sim's truth, so the console's ROS camera
hands perception the calibrated pose (read back through the console's own ``RosCameraStream``)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from core.camera_pose import CameraPose, save_camera_pose, utc_now_iso
from ros.testing import RosProcess, require_or_skip, ros_env
from sim.camera import CameraConfig, camera_pose

require_or_skip()

pytestmark = pytest.mark.slow


def _moved_pose_file(path: Path) -> tuple[Path, np.ndarray]:
    """A file whose camera is the sim's default one moved by 3 cm and turned a little: never the truth."""
    cam_to_world = camera_pose(CameraConfig())
    turn = np.deg2rad(4.0)
    roll = np.eye(4)
    roll[:2, :2] = [[np.cos(turn), -np.sin(turn)], [np.sin(turn), np.cos(turn)]]
    cam_to_world = cam_to_world @ roll
    cam_to_world[:3, 3] += (0.03, -0.02, 0.01)
    pose = CameraPose(setup="eye_to_hand", parent_frame="panda_link0", camera_in_parent=cam_to_world,
                      parent_in_world=np.eye(4), method="REPROJECTION", poses_used=15, calibrated_at=utc_now_iso(),
                      source="test")
    return save_camera_pose(path, pose), cam_to_world


def _latched_camera_transform(child: str, timeout_s: float) -> np.ndarray | None:
    """The latched world -> ``child`` transform on /tf_static, read by a node of this test."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from tf2_msgs.msg import TFMessage

    from ros import conversions as cv
    from ros.sync import LATCHED_QOS

    context = Context()
    rclpy.init(context=context)
    found: list[np.ndarray] = []
    try:
        node = rclpy.create_node("camera_pose_probe", context=context)

        def on_tf(msg: TFMessage) -> None:
            for t in msg.transforms:
                if t.header.frame_id == "world" and t.child_frame_id == child:
                    found.append(cv.matrix_from_transform(t.transform))

        node.create_subscription(TFMessage, "tf_static", on_tf, LATCHED_QOS)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout_s
        while not found and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    finally:
        context.try_shutdown()
    return found[0] if found else None


def test_ros_camera_pose_latches_the_calibrated_transform(tmp_path: Path) -> None:
    ros_env()
    path, cam_to_world = _moved_pose_file(tmp_path / "camera.json")
    with RosProcess(["ros-camera-pose", str(path), "--camera-frame", "wrist_cam_optical"], tmp_path / "pose.log") as proc:
        proc.wait_for("ros-camera-pose ready", 60)
        got = _latched_camera_transform("wrist_cam_optical", 30.0)
    assert got is not None, "no world -> wrist_cam_optical transform on /tf_static"
    np.testing.assert_allclose(got, cam_to_world, atol=1e-6)


def test_ros_sim_publishes_the_file_pose_and_the_console_camera_reads_it(tmp_path: Path) -> None:
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ros.camera_cell import RosCameraStream

    ros_env()
    path, cam_to_world = _moved_pose_file(tmp_path / "camera.json")
    args = ["ros-sim", "--seed", "4", "--objects", "2", "--no-pick", "--no-controllers", "--rate", "5",
            "--tiny-renderer", "--camera-pose", str(path)]
    with RosProcess(args, tmp_path / "sim.log") as proc:
        proc.wait_for("ros-sim ready", 120)
        latched = _latched_camera_transform("camera_color_optical_frame", 30.0)
        context = Context()
        rclpy.init(context=context)
        node = rclpy.create_node("camera_pose_reader", context=context)
        stream = RosCameraStream(node, timeout_s=30.0)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin() -> None:
            from rclpy.executors import ExternalShutdownException

            try:
                while context.ok():
                    executor.spin_once(timeout_sec=0.1)
            except ExternalShutdownException:
                pass

        spinning = threading.Thread(target=spin, daemon=True)
        spinning.start()
        try:
            frame = stream.capture()
        finally:
            context.try_shutdown()
            spinning.join(timeout=5.0)
    assert latched is not None
    np.testing.assert_allclose(latched, cam_to_world, atol=1e-6)
    np.testing.assert_allclose(frame.cam_to_world, cam_to_world, atol=1e-6)
    assert not np.allclose(frame.cam_to_world, camera_pose(CameraConfig()), atol=1e-3), "the sim's truth leaked through"
