"""Hand-eye calibration in the sim, the short form: eye-to-hand (a ChArUco board on the Panda's hand, the
fixed camera's pose) and eye-in-hand (a wrist camera, the board on the table, the camera's mount), each
from at most 15 views and within 2 mm and 0.2 degrees of the sim's truth, on seeds outside the tuning
set (100-104)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.cli import main
from calibration.sim import SimCalibrationConfig, jittered_camera, run_sim_calibration
from calibration.sim_eye_in_hand import EyeInHandConfig, nominal_camera_in_hand, true_camera_in_hand
from calibration.solve import rotation_angle_deg
from core.camera_pose import load_camera_pose
from sim.camera import camera_pose

pytestmark = pytest.mark.slow


def test_sim_calibration_recovers_the_camera_pose() -> None:
    result = run_sim_calibration(SimCalibrationConfig(seed=7, poses=12))
    assert len(result.stations) <= 15
    assert result.calibration.pairs >= 10, "the board should be found in nearly every planned view"
    assert result.translation_error_mm < 2.0, result.method_errors
    assert result.rotation_error_deg < 0.2, result.method_errors
    # The mount is a by-product: it should match the board's real place on the hand too.
    mount_error_mm = np.linalg.norm(result.calibration.board_in_gripper[:3, 3] - result.truth_board_in_gripper[:3, 3])
    assert mount_error_mm * 1000.0 < 3.0
    # Each seed moves the camera: the truth is not one fixed pose.
    assert jittered_camera(8, 0.05).eye != result.camera.eye


def test_a_given_camera_is_the_one_calibrated() -> None:
    """SimCalibrationConfig.camera replaces the seed's jitter, and the truth is where the world renders from."""
    perturbed = jittered_camera(3, 0.08)
    result = run_sim_calibration(SimCalibrationConfig(seed=23, poses=6, camera=perturbed))
    assert result.camera == perturbed
    assert np.allclose(result.base_in_world @ result.truth_camera_in_base, camera_pose(perturbed), atol=1e-6)
    assert result.translation_error_mm < 2.0 and result.rotation_error_deg < 0.2, result.method_errors


def test_the_cli_writes_its_json(tmp_path: Path) -> None:
    out = tmp_path / "calibration.json"
    assert main(["--sim", "--seed", "11", "--poses", "8", "--json", str(out)]) == 0
    document = json.loads(out.read_text())
    assert document["poses_used"] <= 8
    assert document["method"] in document["methods"]
    assert {"TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS", "SHAH", "LI", "REPROJECTION"} <= set(document["methods"])
    assert document["translation_error_mm"] < 2.0 and document["rotation_error_deg"] < 0.2
    assert np.asarray(document["camera_in_base"]).shape == (4, 4)


def test_eye_in_hand_recovers_the_wrist_camera_mount(tmp_path: Path) -> None:
    report, pose_file = tmp_path / "wrist.json", tmp_path / "wrist-camera.json"
    assert main(["--sim", "--setup", "eye-in-hand", "--seed", "17", "--poses", "9", "--json", str(report),
                 "--camera-pose-out", str(pose_file)]) == 0
    document = json.loads(report.read_text())
    assert document["setup"] == "eye_in_hand" and document["poses_planned"] <= 9
    assert document["poses_used"] >= 8, "the board should be found in nearly every planned view"
    assert document["translation_error_mm"] < 2.0 and document["rotation_error_deg"] < 0.2, document["methods"]
    assert document["board_error_mm"] < 3.0
    # The truth is the seed's own mount, not the nominal one the views were planned from; the answer is
    # far closer to it than the nominal mount is.
    truth_in_hand = np.asarray(document["truth_camera_in_hand"])
    assert np.allclose(truth_in_hand, true_camera_in_hand(EyeInHandConfig(seed=17)))
    nominal = nominal_camera_in_hand()
    assert np.linalg.norm(truth_in_hand[:3, 3] - nominal[:3, 3]) * 1000.0 > 5 * document["translation_error_mm"]
    assert rotation_angle_deg(truth_in_hand, nominal) > 5 * document["rotation_error_deg"]
    # The camera-pose file holds the same answer, in the gripper frame it was solved in.
    pose = load_camera_pose(pose_file)
    assert pose.setup == "eye_in_hand" and pose.parent_frame == "panda_grasptarget" and not pose.is_fixed
    assert np.allclose(pose.camera_in_parent, document["camera_in_gripper"], atol=1e-8)
    assert pose.poses_used == document["poses_used"] and pose.method == document["method"]
