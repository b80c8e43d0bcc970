"""Camera-pose files (``core.camera_pose``) and the cells that carry a given pose: the file round-trips,
a bad file is refused with its path and the reason, a wrist camera's file cannot place a fixed camera,
and a sim world that reports a pose stamps its frames with it while rendering from its true camera."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from console.cli import main
from core.camera_pose import (
    CameraPose,
    CameraPoseError,
    apply_camera_pose,
    load_camera_pose,
    save_camera_pose,
    utc_now_iso,
)
from sim import SceneSpec, SimWorld
from sim.camera import CameraConfig, camera_at, camera_pose


def _rotation_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    m = np.eye(4)
    m[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    return m


def _pose(setup: str = "eye_to_hand") -> CameraPose:
    camera_in_base = _rotation_z(30.0)
    camera_in_base[:3, 3] = (0.9, -0.1, 0.8)
    base_in_world = np.eye(4)
    base_in_world[:3, 3] = (-0.1, 0.2, 0.6)
    return CameraPose(setup=setup, parent_frame="panda_link0" if setup == "eye_to_hand" else "panda_hand",  # type: ignore[arg-type]
                      camera_in_parent=camera_in_base, parent_in_world=base_in_world, method="REPROJECTION",
                      poses_used=15, calibrated_at=utc_now_iso(), residuals={"reprojection_rms_px": 0.07},
                      source="sim seed 1")


def test_a_camera_pose_file_round_trips_and_composes_the_parent(tmp_path: Path) -> None:
    pose = _pose()
    path = save_camera_pose(tmp_path / "cal" / "camera.json", pose)
    back = load_camera_pose(path)
    np.testing.assert_allclose(back.camera_in_parent, pose.camera_in_parent)
    np.testing.assert_allclose(back.cam_to_world, pose.parent_in_world @ pose.camera_in_parent)
    np.testing.assert_allclose(back.cam_to_world[:3, 3], (0.8, 0.1, 1.4), atol=1e-12)
    assert back.method == "REPROJECTION" and back.poses_used == 15 and back.residuals == {"reprojection_rms_px": 0.07}
    assert "REPROJECTION from 15 poses" in back.summary() and "0.07 px" in back.summary()
    assert not list(tmp_path.glob("cal/*.partial")), "the write is atomic: no partial file left behind"


def test_a_wrist_camera_cannot_place_a_fixed_camera() -> None:
    pose = _pose("eye_in_hand")
    with pytest.raises(CameraPoseError, match="moves with the arm"):
        _ = pose.cam_to_world


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.update(format="something-else"), "not a camera-pose file"),
        (lambda d: d.update(version=99), "version 99"),
        (lambda d: d.pop("camera_in_parent"), "missing camera_in_parent"),
        (lambda d: d.update(camera_in_parent=[[1, 0], [0, 1]]), "must be 4x4"),
        (lambda d: d.update(camera_in_parent=[[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), "not a rotation"),
        (lambda d: d.update(setup="eye_on_table"), "setup must be one of"),
        (lambda d: d.update(residuals={"rms": "low"}), "finite numbers"),
    ],
)
def test_a_bad_file_is_refused_naming_the_file(tmp_path: Path, edit: object, message: str) -> None:
    document = _pose().to_dict()
    edit(document)  # type: ignore[operator]
    path = tmp_path / "camera.json"
    path.write_text(json.dumps(document))
    with pytest.raises(CameraPoseError, match=message) as error:
        load_camera_pose(path)
    assert str(path) in str(error.value)


def test_unreadable_and_non_json_files_are_refused(tmp_path: Path) -> None:
    with pytest.raises(CameraPoseError, match="cannot read it"):
        load_camera_pose(tmp_path / "absent.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CameraPoseError, match="not JSON"):
        load_camera_pose(tmp_path / "bad.json")


def test_camera_at_places_any_pose_roll_included() -> None:
    nominal = camera_pose(CameraConfig())
    moved = nominal @ _rotation_z(25.0)  # a roll about the optical axis: not an eye/target change
    moved[:3, 3] += (0.02, -0.01, 0.03)
    np.testing.assert_allclose(camera_pose(camera_at(CameraConfig(), moved)), moved, atol=1e-6)


def test_a_sim_world_reports_the_given_pose_but_renders_from_its_own() -> None:
    world = SimWorld(SceneSpec(seed=5, entries=("red_cube_small",)), use_egl=False)
    try:
        truth = world.render()
        np.testing.assert_allclose(truth.cam_to_world, world.true_camera_pose, atol=1e-6)
        believed = world.true_camera_pose @ _rotation_z(3.0)
        apply_camera_pose(world, CameraPose(
            setup="eye_to_hand", parent_frame="panda_link0", camera_in_parent=believed, parent_in_world=np.eye(4),
            method="TSAI", poses_used=3, calibrated_at=utc_now_iso()))
        frame = world.render()
        preview = world.capture_preview(0.5)
        np.testing.assert_allclose(frame.cam_to_world, believed)
        np.testing.assert_allclose(preview.cam_to_world, believed)
        assert frame.meta["camera_pose"] == "reported"
        np.testing.assert_array_equal(frame.rgb, truth.rgb)  # the same picture: only the pose it carries changed
        world.report_camera_pose(None)
        np.testing.assert_allclose(world.render().cam_to_world, world.true_camera_pose, atol=1e-6)
    finally:
        world.close()


def test_a_cell_without_the_face_is_refused() -> None:
    with pytest.raises(CameraPoseError, match="cannot take a camera pose"):
        apply_camera_pose(object(), _pose())


def test_the_console_refuses_a_bad_camera_pose_before_starting(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.json").write_text("[]")
    assert main(["--port", "0", "--camera-pose", str(tmp_path / "bad.json")]) == 2
    assert "--camera-pose:" in capsys.readouterr().err
    wrist = save_camera_pose(tmp_path / "wrist.json", _pose("eye_in_hand"))
    assert main(["--port", "0", "--camera-pose", str(wrist)]) == 2
    err = capsys.readouterr().err
    assert "needs an eye_to_hand calibration" in err and "Traceback" not in err
