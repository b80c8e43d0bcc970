"""The calibration benchmark's perturbation is the move it says (a distance and an angle, seeded), and
a camera moved by it renders from that pose; its flags are checked before anything runs."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.calibration import Perturbation, main
from calibration.solve import rotation_angle_deg
from sim.camera import CameraConfig, camera_at, camera_pose


@pytest.mark.parametrize("seed", [0, 1, 61000])
def test_the_perturbation_moves_and_turns_the_camera_by_exactly_its_amounts(seed: int) -> None:
    move = Perturbation.seeded(seed, 0.02, 3.0)
    nominal = camera_pose(CameraConfig())
    moved = camera_pose(camera_at(CameraConfig(), nominal @ move.matrix()))
    assert np.linalg.norm(moved[:3, 3] - nominal[:3, 3]) == pytest.approx(0.02, abs=1e-6)
    assert rotation_angle_deg(moved, nominal) == pytest.approx(3.0, abs=1e-3)
    assert Perturbation.seeded(seed, 0.02, 3.0) == move
    assert Perturbation.seeded(seed + 1, 0.02, 3.0) != move


@pytest.mark.parametrize("argv", [["picks", "--scenes", "0"], ["accuracy", "--setup", "eye-on-table"],
                                  ["picks", "--translation-m", "1"], ["sideways"]])
def test_bad_flags_stop_before_anything_runs(argv: list[str]) -> None:
    with pytest.raises(SystemExit) as stopped:
        main(argv)
    assert stopped.value.code == 2
