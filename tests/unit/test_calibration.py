"""Hand-eye calibration (calibration/): every solver on synthetic pose pairs with a known answer, eye-to-hand
and eye-in-hand, the reprojection refinement, the ChArUco board's image, its detection and PnP pose in a
view warped by a known homography, the CLI's argument checks and its camera-pose file."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibration.board import BoardSpec, board_pose, detect_board, detect_corners
from calibration.cli import build_parser, main
from calibration.solve import (
    HAND_EYE_METHODS,
    REFINED_METHOD,
    ROBOT_WORLD_METHODS,
    CalibrationError,
    PosePair,
    invert,
    rotation_angle_deg,
    solve_eye_in_hand,
    solve_eye_to_hand,
)
from core.camera_pose import load_camera_pose
from core.frames import CameraIntrinsics, RGBDFrame

INTRINSICS = CameraIntrinsics(640, 480, 461.0, 461.0, 319.5, 239.5)


def _observed(spec: BoardSpec, gripper: np.ndarray, board_in_camera: np.ndarray, rng: np.random.Generator,
              corner_noise_px: float) -> PosePair | None:
    """The pair a station gives: the corners projected and noised, the board pose from PnP on them
    (as the sim's run makes its pairs); None when a corner is behind or too near the camera."""
    points = spec.corners_m @ board_in_camera[:3, :3].T + board_in_camera[:3, 3]
    if np.any(points[:, 2] < 0.2):
        return None
    pixels = np.column_stack([INTRINSICS.fx * points[:, 0] / points[:, 2] + INTRINSICS.cx,
                              INTRINSICS.fy * points[:, 1] / points[:, 2] + INTRINSICS.cy])
    pixels += rng.normal(0.0, corner_noise_px, pixels.shape)
    detection = board_pose(spec, np.arange(len(pixels)), pixels, INTRINSICS)
    assert detection is not None
    return PosePair(gripper, detection.board_in_camera, detection.object_points, detection.image_points)


def _pose(rng: np.random.Generator, rotation_std: float, translation: np.ndarray, translation_std: float) -> np.ndarray:
    rotation, _ = cv2.Rodrigues(rng.normal(size=3) * rotation_std)
    out = np.eye(4)
    out[:3, :3] = rotation
    out[:3, 3] = translation + rng.normal(size=3) * translation_std
    return out


def _look_at(eye: np.ndarray, target: np.ndarray, up: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV camera -> world, looking from eye at target, ``up`` up in the image."""
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    out = np.eye(4)
    out[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    out[:3, 3] = eye
    return out


def _scene(seed: int, n: int, corner_noise_px: float) -> tuple[list[PosePair], np.ndarray, np.ndarray]:
    """n stations of a board on a gripper seen by a fixed camera, with the corners projected and noised and
    the board pose from PnP on them (as the sim's run makes its pairs). Returns (pairs, camera, mount)."""
    rng = np.random.default_rng(seed)
    camera = _look_at(np.array([0.95, 0.02, 0.9]), np.array([0.45, 0.0, 0.0]))
    mount = _pose(rng, 0.3, np.array([0.0, -0.1, 0.03]), 0.01)
    spec = BoardSpec()
    pairs = []
    while len(pairs) < n:
        centre = np.array([0.55, 0.0, 0.35]) + rng.uniform(-0.1, 0.1, 3)
        facing = _look_at(centre, camera[:3, 3])  # board z toward the camera...
        board = facing @ np.diag([1.0, -1.0, -1.0, 1.0])  # ...flipped: board z into the board
        tilt = _pose(rng, 0.45, np.zeros(3), 0.0)
        board[:3, :3] = board[:3, :3] @ tilt[:3, :3]
        gripper = board @ invert(mount)
        pair = _observed(spec, gripper, invert(camera) @ gripper @ mount, rng, corner_noise_px)
        if pair is not None:
            pairs.append(pair)
    return pairs, camera, mount


def _wrist_scene(seed: int, n: int, corner_noise_px: float) -> tuple[list[PosePair], np.ndarray, np.ndarray]:
    """n stations of a wrist camera looking down at a board on the table from 0.3-0.45 m, tilted and
    rolled. Returns (pairs, the camera in the gripper, the board in the base)."""
    rng = np.random.default_rng(seed)
    spec = BoardSpec()
    camera_in_gripper = _pose(rng, 0.05, np.array([0.065, 0.0, -0.065]), 0.005)
    board_in_base = np.diag([1.0, -1.0, -1.0, 1.0])  # face up
    board_in_base[:3, 3] = (0.36, 0.0, 0.005)
    centre = board_in_base[:3, :3] @ np.array([0.14, 0.1, 0.0]) + board_in_base[:3, 3]
    pairs = []
    while len(pairs) < n:
        eye = centre + np.array([*rng.uniform(-0.18, 0.18, 2), rng.uniform(0.3, 0.45)])
        camera = _look_at(eye, centre + np.array([*rng.uniform(-0.03, 0.03, 2), 0.0]), up=(1.0, 0.0, 0.0))
        roll, _ = cv2.Rodrigues(np.array([0.0, 0.0, rng.uniform(-0.8, 0.8)]))  # about the optical axis
        camera[:3, :3] = camera[:3, :3] @ roll
        gripper = camera @ invert(camera_in_gripper)
        pair = _observed(spec, gripper, invert(camera) @ board_in_base, rng, corner_noise_px)
        if pair is not None:
            pairs.append(pair)
    return pairs, camera_in_gripper, board_in_base


def test_every_method_recovers_an_exact_camera_pose() -> None:
    pairs, camera, mount = _scene(seed=1, n=10, corner_noise_px=0.0)
    result = solve_eye_to_hand(pairs, INTRINSICS)
    names = {m.method for m in result.methods}
    assert names == {n for n, _ in HAND_EYE_METHODS} | {n for n, _ in ROBOT_WORLD_METHODS} | {REFINED_METHOD}
    for method in result.methods:
        assert np.linalg.norm(method.camera_in_parent[:3, 3] - camera[:3, 3]) < 1e-4, method.method
        assert rotation_angle_deg(method.camera_in_parent, camera) < 1e-3, method.method
        assert method.translation_max_mm < 0.1 and method.rotation_max_deg < 1e-2
    assert np.linalg.norm(result.board_in_gripper[:3, 3] - mount[:3, 3]) < 1e-4
    assert result.pairs == 10 and result.failed_methods == ()
    base = np.eye(4)
    base[:3, 3] = (0.1, -0.2, 0.05)
    assert np.allclose(result.camera_in_world(base), base @ camera, atol=1e-6)


def test_noisy_corners_stay_within_the_target_and_the_refinement_is_chosen() -> None:
    pairs, camera, _ = _scene(seed=2, n=15, corner_noise_px=0.3)
    result = solve_eye_to_hand(pairs, INTRINSICS)
    assert np.linalg.norm(result.camera_in_base[:3, 3] - camera[:3, 3]) * 1000.0 < 2.0
    assert rotation_angle_deg(result.camera_in_base, camera) < 0.2
    # The refinement minimises the reprojection error the choice is made on.
    refined = result.by_method(REFINED_METHOD)
    assert result.method == REFINED_METHOD
    assert refined.reprojection_rms_px is not None and refined.reprojection_rms_px < 0.4
    assert all(m.reprojection_rms_px is not None and m.reprojection_rms_px >= refined.reprojection_rms_px - 1e-9
               for m in result.methods)


def test_without_corners_the_smallest_spread_is_chosen() -> None:
    pairs, camera, _ = _scene(seed=3, n=12, corner_noise_px=0.2)
    bare = [PosePair(p.gripper_in_base, p.board_in_camera) for p in pairs]
    result = solve_eye_to_hand(bare)
    assert REFINED_METHOD not in {m.method for m in result.methods}
    assert result.by_method(result.method).translation_rms_mm == min(m.translation_rms_mm for m in result.methods)
    assert np.linalg.norm(result.camera_in_base[:3, 3] - camera[:3, 3]) * 1000.0 < 5.0


def test_eye_in_hand_every_method_recovers_an_exact_mount() -> None:
    pairs, camera_in_gripper, board_in_base = _wrist_scene(seed=5, n=10, corner_noise_px=0.0)
    result = solve_eye_in_hand(pairs, INTRINSICS)
    assert result.setup == "eye_in_hand" and result.pairs == 10 and result.failed_methods == ()
    names = {m.method for m in result.methods}
    assert names == {n for n, _ in HAND_EYE_METHODS} | {n for n, _ in ROBOT_WORLD_METHODS} | {REFINED_METHOD}
    for method in result.methods:
        assert np.linalg.norm(method.camera_in_parent[:3, 3] - camera_in_gripper[:3, 3]) < 1e-4, method.method
        assert rotation_angle_deg(method.camera_in_parent, camera_in_gripper) < 1e-3, method.method
        assert np.linalg.norm(method.board_in_parent[:3, 3] - board_in_base[:3, 3]) < 1e-4, method.method
        assert method.reprojection_rms_px is not None and method.reprojection_rms_px < 1e-3
    assert np.allclose(result.camera_in_gripper, result.camera_in_parent)
    assert np.allclose(result.board_in_base, result.board_in_parent)
    gripper = pairs[0].gripper_in_base
    # At a station, the answer puts the camera where that station's board pose says it is.
    assert np.allclose(result.camera_in_world(gripper), board_in_base @ invert(pairs[0].board_in_camera), atol=1e-5)


def test_eye_in_hand_noisy_corners_stay_within_the_target_and_the_refinement_is_chosen() -> None:
    pairs, camera_in_gripper, board_in_base = _wrist_scene(seed=6, n=12, corner_noise_px=0.3)
    result = solve_eye_in_hand(pairs, INTRINSICS)
    assert np.linalg.norm(result.camera_in_gripper[:3, 3] - camera_in_gripper[:3, 3]) * 1000.0 < 2.0
    assert rotation_angle_deg(result.camera_in_gripper, camera_in_gripper) < 0.2
    assert np.linalg.norm(result.board_in_base[:3, 3] - board_in_base[:3, 3]) * 1000.0 < 3.0
    refined = result.by_method(REFINED_METHOD)
    assert result.method == REFINED_METHOD
    assert refined.reprojection_rms_px is not None and refined.reprojection_rms_px < 0.4
    assert all(m.reprojection_rms_px is not None and m.reprojection_rms_px >= refined.reprojection_rms_px - 1e-9
               for m in result.methods)
    # The eye-to-hand form on the same pairs is a different problem: it does not fit them.
    wrong = solve_eye_to_hand(pairs, INTRINSICS, refine=False)
    assert min(m.reprojection_rms_px or np.inf for m in wrong.methods) > 10 * (refined.reprojection_rms_px or 0.0)


def test_too_few_pairs_are_refused() -> None:
    pairs, _, _ = _scene(seed=4, n=2, corner_noise_px=0.0)
    with pytest.raises(CalibrationError, match="at least 3"):
        solve_eye_to_hand(pairs)


def test_board_image_maps_pixels_to_metres_exactly() -> None:
    spec = BoardSpec()
    image = spec.image()
    assert image.shape == (5 * 120 + 2 * spec.margin_px, 7 * 120 + 2 * spec.margin_px)
    ids, points = detect_corners(spec, image)
    assert len(ids) == (spec.squares_x - 1) * (spec.squares_y - 1)
    expected = spec.board_to_pixel(spec.corners_m[ids, :2])
    assert np.abs(points - expected).max() < 0.05
    assert np.allclose(spec.pixel_to_board(expected), spec.corners_m[ids, :2])


def test_detection_in_a_warped_view_gives_the_board_pose() -> None:
    spec = BoardSpec()
    rotation, _ = cv2.Rodrigues(np.array([0.35, -0.3, 0.4]))
    truth = np.eye(4)
    truth[:3, :3] = rotation
    truth[:3, 3] = (-0.12, -0.08, 0.6)
    # Board metres -> camera pixels is K [r1 r2 t]; board image pixels -> board metres is a scale and shift.
    to_pixels = INTRINSICS.matrix @ np.column_stack([truth[:3, 0], truth[:3, 1], truth[:3, 3]])
    s, m = spec.metres_per_pixel, spec.margin_px
    image_to_board = np.array([[s, 0.0, (0.5 - m) * s], [0.0, s, (0.5 - m) * s], [0.0, 0.0, 1.0]])
    gray = cv2.warpPerspective(spec.image(), to_pixels @ image_to_board, (INTRINSICS.width, INTRINSICS.height),
                               flags=cv2.INTER_AREA, borderValue=(90,))
    rgb = np.repeat(gray[:, :, None], 3, axis=2).astype(np.uint8)
    frame = RGBDFrame(rgb, np.full((480, 640), np.nan, dtype=np.float32), INTRINSICS, np.eye(4))
    detection = detect_board(spec, frame)
    assert detection is not None and detection.corner_count >= 20
    assert detection.reprojection_error_px < 0.3
    assert np.linalg.norm(detection.board_in_camera[:3, 3] - truth[:3, 3]) * 1000.0 < 1.5
    assert rotation_angle_deg(detection.board_in_camera, truth) < 0.3


def test_a_blank_image_has_no_board() -> None:
    spec = BoardSpec()
    frame = RGBDFrame(np.full((480, 640, 3), 200, dtype=np.uint8), np.zeros((480, 640), dtype=np.float32),
                      INTRINSICS, np.eye(4))
    assert detect_board(spec, frame) is None


def test_board_spec_checks_its_fields() -> None:
    with pytest.raises(ValueError, match="smaller"):
        BoardSpec(marker_m=0.05)
    with pytest.raises(ValueError, match="dictionary"):
        BoardSpec(dictionary="DICT_NOPE")


def test_the_board_image_prints_at_the_boards_scale(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--board-image", str(tmp_path / "board.png")]) == 0
    image = cv2.imread(str(tmp_path / "board.png"), cv2.IMREAD_GRAYSCALE)
    assert image is not None
    spec = BoardSpec()
    assert image.shape == spec.image().shape
    assert "print it at 100%" in capsys.readouterr().out
    ids, _ = detect_corners(spec, np.asarray(cv2.cvtColor(image, cv2.COLOR_GRAY2RGB), dtype=np.uint8))
    assert len(ids) == (spec.squares_x - 1) * (spec.squares_y - 1)  # every inner corner found on the printout


def test_cli_help_and_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    help_text = build_parser().format_help()
    for word in ("--sim", "--seed", "--poses", "--json", "translation_error_mm", "DANIILIDIS"):
        assert word in help_text
    assert main(["--sim", "--poses", "2"]) == 2
    assert "--poses" in capsys.readouterr().err
    for argv, message in ((["--seed", "3"], "--sim, or --arm ros --camera ros"),
                          (["--sim", "--arm", "ros", "--camera", "ros"], "contradict each other"),
                          (["--arm", "ros"], "go together"),
                          (["--sim", "--arm-config", "arm.yaml"], "--arm-config needs --arm ros"),
                          (["--sim", "--speed-scale", "0"], "--speed-scale must be in (0, 1]")):
        assert main(argv) == 2, argv
        assert message in capsys.readouterr().err
    assert build_parser().parse_args(["--sim"]).setup == "eye-to-hand"
    with pytest.raises(SystemExit) as refused:
        main(["--sim", "--setup", "eye-on-table"])
    assert refused.value.code == 2
    assert "--setup" in capsys.readouterr().err


def test_ros_sim_checks_the_wrist_cameras_file_before_starting(tmp_path: Path,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    """``ros-sim --wrist-camera --camera-pose F`` builds the frames' poses from F's mount, so F must be an
    eye-in-hand file; without --wrist-camera a wrist camera's file is refused (the sim's camera is fixed)."""
    from core.camera_pose import CameraPose, save_camera_pose, utc_now_iso
    from ros.cli import main as ros_main

    files = {setup: save_camera_pose(tmp_path / f"{setup}.json", CameraPose(
        setup=setup, parent_frame="panda_grasptarget" if setup == "eye_in_hand" else "panda_link0",
        camera_in_parent=np.eye(4), parent_in_world=np.eye(4), method="drawing", poses_used=0,
        calibrated_at=utc_now_iso())) for setup in ("eye_to_hand", "eye_in_hand")}
    assert ros_main(["ros-sim", "--wrist-camera"]) == 2
    assert "--wrist-camera needs --no-pick" in capsys.readouterr().err
    assert ros_main(["ros-sim", "--wrist-camera", "--no-pick", "--camera-pose", str(files["eye_to_hand"])]) == 2
    assert "--wrist-camera needs an eye_in_hand file" in capsys.readouterr().err
    assert ros_main(["ros-sim", "--camera-pose", str(files["eye_in_hand"])]) == 2
    assert "needs an eye_to_hand calibration" in capsys.readouterr().err
    assert ros_main(["ros-sim", "--objects", "11"]) == 2
    assert "between 0 and 10" in capsys.readouterr().err


@pytest.mark.parametrize("setup", ["eye-to-hand", "eye-in-hand"])
def test_cli_writes_a_camera_pose_file_that_loads_back(setup: str, tmp_path: Path,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    """The CLI's --camera-pose-out on a solved run (the sim's run replaced by the solver on synthetic
    pairs, so that this stays fast): the file holds the chosen answer, its parent and its residuals."""
    import calibration.sim as sim_module
    import calibration.sim_eye_in_hand as eye_in_hand_module

    parent_in_world = np.eye(4)
    parent_in_world[:3, 3] = (0.2, -0.1, 0.4)
    common = {"stations": (), "timing_s": {"total_s": 0.0}, "translation_error_mm": 0.0, "rotation_error_deg": 0.0}
    if setup == "eye-in-hand":
        pairs, _, _ = _wrist_scene(seed=7, n=6, corner_noise_px=0.1)
        calibration = solve_eye_in_hand(pairs, INTRINSICS)
        common["method_errors"] = {m.method: (0.0, 0.0) for m in calibration.methods}

        def fake_wrist(config: eye_in_hand_module.EyeInHandConfig) -> eye_in_hand_module.EyeInHandSimResult:
            return eye_in_hand_module.EyeInHandSimResult(
                config=config, camera=config.camera, calibration=calibration, parent_frame="panda_grasptarget",
                truth_camera_in_hand=np.eye(4), truth_camera_in_gripper=np.eye(4), truth_board_in_base=np.eye(4),
                gripper_in_world=parent_in_world, **common)

        monkeypatch.setattr(eye_in_hand_module, "run_eye_in_hand_calibration", fake_wrist)
        expected_parent, matrix_key = "panda_grasptarget", "camera_in_gripper"
    else:
        pairs, _, _ = _scene(seed=8, n=6, corner_noise_px=0.1)
        calibration = solve_eye_to_hand(pairs, INTRINSICS)
        common["method_errors"] = {m.method: (0.0, 0.0) for m in calibration.methods}

        def fake_fixed(config: sim_module.SimCalibrationConfig) -> sim_module.SimCalibrationResult:
            return sim_module.SimCalibrationResult(
                config=config, camera=sim_module.NOMINAL_CAMERA, calibration=calibration,
                truth_camera_in_base=np.eye(4), truth_board_in_gripper=np.eye(4), base_in_world=parent_in_world,
                **common)

        monkeypatch.setattr(sim_module, "run_sim_calibration", fake_fixed)
        expected_parent, matrix_key = "panda_link0", "camera_in_base"
    pose_file, report = tmp_path / "pose" / "camera.json", tmp_path / "report.json"
    assert main(["--sim", "--setup", setup, "--seed", "42", "--poses", "6", "--json", str(report),
                 "--camera-pose-out", str(pose_file)]) == 0
    loaded = load_camera_pose(pose_file)
    assert loaded.setup == setup.replace("-", "_") and loaded.parent_frame == expected_parent
    assert np.allclose(loaded.camera_in_parent, calibration.camera_in_parent, atol=1e-12)
    assert np.allclose(loaded.parent_in_world, parent_in_world)
    assert loaded.method == calibration.method and loaded.poses_used == 6 and loaded.source == "sim seed 42"
    chosen = calibration.chosen()
    assert loaded.residuals["reprojection_rms_px"] == pytest.approx(chosen.reprojection_rms_px)
    assert loaded.residuals["translation_rms_mm"] == pytest.approx(chosen.translation_rms_mm)
    document = json.loads(report.read_text())
    assert document["setup"] == loaded.setup
    assert np.allclose(document[matrix_key], loaded.camera_in_parent, atol=1e-8)
