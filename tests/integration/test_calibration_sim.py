"""Eye-to-hand calibration in the sim, the short form: a ChArUco board on the Panda's hand, at most 15
views, the fixed camera's pose recovered within 2 mm and 0.2 degrees of the sim's truth."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from calibration.cli import main
from calibration.sim import SimCalibrationConfig, jittered_camera, run_sim_calibration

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


def test_the_cli_writes_its_json(tmp_path: Path) -> None:
    out = tmp_path / "calibration.json"
    assert main(["--sim", "--seed", "11", "--poses", "8", "--json", str(out)]) == 0
    document = json.loads(out.read_text())
    assert document["poses_used"] <= 8
    assert document["method"] in document["methods"]
    assert {"TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS", "SHAH", "LI", "REPROJECTION"} <= set(document["methods"])
    assert document["translation_error_mm"] < 2.0 and document["rotation_error_deg"] < 0.2
    assert np.asarray(document["camera_in_base"]).shape == (4, 4)
