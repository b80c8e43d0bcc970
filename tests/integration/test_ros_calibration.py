"""Calibration over ROS 2, as a user runs it: ``ros-sim --calibration-board`` holds a ChArUco board on its
hand and publishes a deliberately wrong camera pose (a bumped camera: 2 cm and 3 degrees off), and
``pick-console calibrate --arm ros --camera ros`` drives the arm through FollowJointTrajectory, sees the
board through the camera topics and recovers the pose the sim really renders from."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ros.testing import REPO, RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow


def test_calibrate_over_ros_recovers_a_bumped_camera(tmp_path: Path) -> None:
    from calibration.solve import rotation_angle_deg
    from core.camera_pose import CameraPose, load_camera_pose, save_camera_pose, utc_now_iso
    from sim.camera import CameraConfig, camera_pose

    truth = camera_pose(CameraConfig())  # ros-sim renders from the default camera
    bump = np.eye(4)
    angle = np.deg2rad(3.0)
    bump[1:3, 1:3] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    bump[:3, 3] = (0.02, 0.0, 0.0)
    believed = truth @ bump
    wrong = save_camera_pose(tmp_path / "wrong.json", CameraPose(
        setup="eye_to_hand", parent_frame="panda_link0", camera_in_parent=believed, parent_in_world=np.eye(4),
        method="tape measure", poses_used=0, calibrated_at=utc_now_iso()))
    env = ros_env()
    sim_args = ["ros-sim", "--seed", "11", "--objects", "1", "--no-pick", "--calibration-board", "--rate", "10",
                "--camera-pose", str(wrong)]
    with RosProcess(sim_args, tmp_path / "sim.log") as sim:
        sim.wait_for("ros-sim ready", 120)
        report, answer = tmp_path / "report.json", tmp_path / "camera.json"
        run = subprocess.run(
            [sys.executable, "-m", "calibration", "--arm", "ros", "--camera", "ros", "--seed", "11", "--poses", "8",
             "--speed-scale", "0.5", "--json", str(report), "--camera-pose-out", str(answer)],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "corners" in run.stdout and "from the pose the cell had" in run.stdout
    document = json.loads(report.read_text())
    assert document["source"] == "ros" and document["poses_used"] >= 6
    calibrated = load_camera_pose(answer)
    assert calibrated.source == "ros" and calibrated.parent_frame == "panda_link0"
    estimate = calibrated.cam_to_world
    translation_mm = float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1000.0)
    rotation_deg = rotation_angle_deg(estimate, truth)
    assert translation_mm < 2.0 and rotation_deg < 0.2, (translation_mm, rotation_deg, document["method"])
    # The answer is measured, not the pose the cell published: the report says how far the camera "moved".
    assert document["change_from_before_mm"] == pytest.approx(20.0, abs=2.0)
    assert document["change_from_before_deg"] == pytest.approx(3.0, abs=0.2)


def test_calibrate_a_wrist_camera_over_ros(tmp_path: Path) -> None:
    """Eye-in-hand over ROS: ``ros-sim --wrist-camera --calibration-board`` streams a camera riding on the
    hand (the seed's true mount) over a board on the table, its frames' poses built from a mount 1 cm and
    2 degrees off the truth; ``calibrate --setup eye-in-hand`` finds the true mount in the gripper frame."""
    from calibration.sim_eye_in_hand import EyeInHandConfig, hand_in_gripper, true_camera_in_hand
    from calibration.solve import rotation_angle_deg
    from core.camera_pose import CameraPose, load_camera_pose, save_camera_pose, utc_now_iso
    from sim import SceneSpec, SimWorld

    seed = 11
    world = SimWorld(SceneSpec(seed=seed, num_objects=0), use_egl=False)
    try:
        truth = hand_in_gripper(world) @ true_camera_in_hand(EyeInHandConfig(seed=seed))
        gripper_frame = world.describe_arm().gripper_frame
    finally:
        world.close()
    bump = np.eye(4)
    angle = np.deg2rad(2.0)
    bump[0:2, 0:2] = [[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]]
    bump[:3, 3] = (0.0, 0.01, 0.0)
    wrong = save_camera_pose(tmp_path / "wrong-mount.json", CameraPose(
        setup="eye_in_hand", parent_frame=gripper_frame, camera_in_parent=truth @ bump, parent_in_world=np.eye(4),
        method="drawing", poses_used=0, calibrated_at=utc_now_iso()))
    env = ros_env()
    sim_args = ["ros-sim", "--seed", str(seed), "--objects", "0", "--no-pick", "--calibration-board", "--wrist-camera",
                "--rate", "10", "--camera-pose", str(wrong)]
    with RosProcess(sim_args, tmp_path / "sim.log") as sim:
        sim.wait_for("ros-sim ready", 120)
        report, answer = tmp_path / "report.json", tmp_path / "wrist.json"
        run = subprocess.run(
            [sys.executable, "-m", "calibration", "--arm", "ros", "--camera", "ros", "--setup", "eye-in-hand",
             "--seed", str(seed), "--poses", "8", "--speed-scale", "0.5", "--json", str(report),
             "--camera-pose-out", str(answer)],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
    assert "views planned around the board" in run.stdout and "from the mount the cell had" in run.stdout
    document = json.loads(report.read_text())
    assert document["source"] == "ros" and document["setup"] == "eye_in_hand" and document["poses_used"] >= 6
    calibrated = load_camera_pose(answer)
    assert calibrated.setup == "eye_in_hand" and calibrated.parent_frame == gripper_frame
    translation_mm = float(np.linalg.norm(calibrated.camera_in_parent[:3, 3] - truth[:3, 3]) * 1000.0)
    rotation_deg = rotation_angle_deg(calibrated.camera_in_parent, truth)
    assert translation_mm < 2.0 and rotation_deg < 0.2, (translation_mm, rotation_deg, document["method"])
    # Measured, not the mount the frames carried: the report says how far the mount "moved".
    assert document["change_from_before_mm"] == pytest.approx(10.0, abs=2.0)
    assert document["change_from_before_deg"] == pytest.approx(2.0, abs=0.2)
