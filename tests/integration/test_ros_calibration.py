"""Calibration over ROS 2: ``calibration.cell.calibrate_cell`` drives ``ros-sim``'s arm through
FollowJointTrajectory with the board on its hand (``--calibration-board``), sees it through the camera
topics, and recovers the camera pose ``ros-sim`` renders from (which it publishes on ``/tf_static``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ros.testing import RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow


def test_calibration_over_ros_recovers_the_sim_camera(tmp_path: Path) -> None:
    from calibration.cell import calibrate_cell
    from calibration.sim import SimCalibrationConfig
    from calibration.solve import rotation_angle_deg
    from ros.cell import RosCell

    ros_env()
    args = ["ros-sim", "--seed", "11", "--objects", "1", "--no-pick", "--calibration-board", "--rate", "10"]
    with RosProcess(args, tmp_path / "sim.log") as sim:
        sim.wait_for("ros-sim ready", 120)
        cell = RosCell()
        try:
            truth = cell.capture().cam_to_world  # ros-sim publishes the pose it renders from
            messages: list[str] = []
            result = calibrate_cell(cell.ros_arm, cell, cell.table_height,
                                    SimCalibrationConfig(seed=11, poses=8, speed_scale=0.5), progress=messages.append)
        finally:
            cell.close()
    estimate = result.camera_in_world
    translation_mm = float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1000.0)
    rotation_deg = rotation_angle_deg(estimate, truth)
    assert result.calibration.pairs >= 6, messages
    assert translation_mm < 2.0 and rotation_deg < 0.2, (translation_mm, rotation_deg, result.calibration.method)
    change_mm, change_deg = result.change_from_before
    assert change_mm == pytest.approx(translation_mm) and change_deg == pytest.approx(rotation_deg)
    assert any("corners" in m for m in messages)
