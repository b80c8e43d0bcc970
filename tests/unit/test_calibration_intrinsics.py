"""Intrinsics calibration from photos of the board: synthetic photos of the printed board through a
known camera (each pixel undistorted and mapped back to the board image through the pose's homography)
give back that camera and its lens distortion, the CLI writes the ROS camera_info YAML, and bad input is
refused with a message."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from calibration.board import BoardSpec
from calibration.cli import main
from calibration.intrinsics import MIN_VIEWS, calibrate_intrinsics, camera_info_yaml
from calibration.solve import CalibrationError

WIDTH, HEIGHT = 640, 480
TRUE_K = np.array([[610.0, 0.0, 326.0], [0.0, 604.0, 236.0], [0.0, 0.0, 1.0]])


def _rotation(rx_deg: float, ry_deg: float, rz_deg: float) -> np.ndarray:
    rotation, _ = cv2.Rodrigues(np.deg2rad([rx_deg, 0.0, 0.0]))
    ry, _ = cv2.Rodrigues(np.deg2rad([0.0, ry_deg, 0.0]))
    rz, _ = cv2.Rodrigues(np.deg2rad([0.0, 0.0, rz_deg]))
    return rotation @ ry @ rz


def photograph(spec: BoardSpec, rotation: np.ndarray, centre_in_camera: np.ndarray,
               distortion: np.ndarray | None = None) -> np.ndarray:
    """The printed board seen by the camera ``TRUE_K`` (with ``distortion``, OpenCV's model) with the board's
    centre at ``centre_in_camera``, on a grey background: each pixel, undistorted, maps back to the board
    image through the homography camera x [r1 r2 t] x (board image pixel -> board metres)."""
    width_m, height_m = spec.size_m
    t = centre_in_camera - rotation @ np.array([width_m / 2.0, height_m / 2.0, 0.0])
    m, offset = spec.metres_per_pixel, (0.5 - spec.margin_px) * spec.metres_per_pixel
    to_metres = np.array([[m, 0.0, offset], [0.0, m, offset], [0.0, 0.0, 1.0]])
    homography = TRUE_K @ np.column_stack([rotation[:, 0], rotation[:, 1], t]) @ to_metres
    u, v = np.meshgrid(np.arange(WIDTH, dtype=np.float64), np.arange(HEIGHT, dtype=np.float64))
    pixels = np.stack([u.ravel(), v.ravel()], axis=1)
    if distortion is not None:
        pixels = cv2.undistortPoints(pixels.reshape(-1, 1, 2), TRUE_K, distortion, P=TRUE_K).reshape(-1, 2)
    board = np.linalg.inv(homography) @ np.vstack([pixels.T, np.ones(len(pixels))])
    maps = (board[:2] / board[2]).astype(np.float32).reshape(2, HEIGHT, WIDTH)
    gray = cv2.remap(spec.image(), maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                     borderValue=128)
    return np.repeat(gray[:, :, None], 3, axis=2)


def photo_set(spec: BoardSpec, count: int, seed: int = 0,
              distortion: np.ndarray | None = None) -> list[tuple[str, np.ndarray]]:
    """Photos as an operator takes them: the board tilted different ways, some views near the image's
    middle and some out towards its corners."""
    rng = np.random.default_rng(seed)
    photos = []
    for index in range(count):
        sign = 1.0 if index % 2 == 0 else -1.0
        rotation = _rotation(sign * rng.uniform(15, 35), -sign * rng.uniform(10, 30), rng.uniform(-30, 30))
        depth = rng.uniform(0.4, 0.55)
        reach = 0.0 if index < 2 else 0.3 * depth
        centre = np.array([rng.uniform(-reach, reach), rng.uniform(-0.75 * reach, 0.75 * reach), depth])
        photos.append((f"view-{index}.png", photograph(spec, rotation, centre, distortion)))
    return photos


def test_photos_of_the_board_give_back_the_camera() -> None:
    spec = BoardSpec()
    result = calibrate_intrinsics(spec, photo_set(spec, 10))
    assert result.views_used == 10 and (result.width, result.height) == (WIDTH, HEIGHT)
    k = result.camera_matrix
    assert k[0, 0] == pytest.approx(TRUE_K[0, 0], rel=0.01) and k[1, 1] == pytest.approx(TRUE_K[1, 1], rel=0.01)
    assert k[0, 2] == pytest.approx(TRUE_K[0, 2], abs=3.0) and k[1, 2] == pytest.approx(TRUE_K[1, 2], abs=3.0)
    assert result.rms_px < 0.5
    assert _worst_shift_px(result.camera_matrix, result.distortion, np.zeros(5)) < 1.0  # no distortion to find


def test_a_lens_distortion_is_found() -> None:
    spec = BoardSpec()
    truth = np.array([-0.15, 0.05, 0.0, 0.0, 0.0])
    result = calibrate_intrinsics(spec, photo_set(spec, 14, seed=5, distortion=truth))
    assert result.views_used >= 12
    k = result.camera_matrix
    assert k[0, 0] == pytest.approx(TRUE_K[0, 0], rel=0.01) and k[0, 2] == pytest.approx(TRUE_K[0, 2], abs=3.0)
    assert _worst_shift_px(k, result.distortion, truth) < 1.0
    assert result.distortion[0] == pytest.approx(truth[0], abs=0.03)


def _worst_shift_px(camera: np.ndarray, distortion: np.ndarray, truth: np.ndarray) -> float:
    """How far apart the answer's distortion and the truth's move a pixel (both through the answer's camera
    matrix), at worst over the image's middle 80%: the coefficients trade against each other, so where the
    model puts a pixel is what matters, and the outermost corners are where no photo reaches."""
    u, v = np.meshgrid(np.linspace(0.1 * WIDTH, 0.9 * WIDTH, 17), np.linspace(0.1 * HEIGHT, 0.9 * HEIGHT, 13))
    grid = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    ours = cv2.undistortPoints(grid, camera, distortion, P=camera).reshape(-1, 2)
    true = cv2.undistortPoints(grid, camera, truth, P=camera).reshape(-1, 2)
    return float(np.linalg.norm(ours - true, axis=1).max())


def test_too_few_photos_or_mixed_sizes_are_refused() -> None:
    spec = BoardSpec()
    photos = photo_set(spec, MIN_VIEWS - 1)
    blank = ("blank.png", np.full((HEIGHT, WIDTH, 3), 128, dtype=np.uint8))
    with pytest.raises(CalibrationError, match=f"{MIN_VIEWS - 1} of {MIN_VIEWS} images show the board"):
        calibrate_intrinsics(spec, [*photos, blank])
    small = ("small.png", np.zeros((240, 320, 3), dtype=np.uint8))
    with pytest.raises(CalibrationError, match="differ in size"):
        calibrate_intrinsics(spec, [*photos, small])


def test_the_cli_writes_camera_info_a_ros_driver_loads(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = BoardSpec()
    folder = tmp_path / "photos"
    folder.mkdir()
    for name, image in photo_set(spec, 8, seed=3):
        cv2.imwrite(str(folder / name), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    (folder / "notes.txt").write_text("not an image")
    info, report = tmp_path / "camera.yaml", tmp_path / "intrinsics.json"
    assert main(["--intrinsics", str(folder), "--camera-info-out", str(info), "--json", str(report)]) == 0
    assert "8 of 8 images" in capsys.readouterr().out
    loaded = yaml.safe_load(info.read_text())
    assert (loaded["image_width"], loaded["image_height"]) == (WIDTH, HEIGHT)
    assert loaded["distortion_model"] == "plumb_bob" and len(loaded["distortion_coefficients"]["data"]) == 5
    k = np.array(loaded["camera_matrix"]["data"]).reshape(3, 3)
    np.testing.assert_allclose(k, TRUE_K, rtol=0.01, atol=3.0)
    p = np.array(loaded["projection_matrix"]["data"]).reshape(3, 4)
    np.testing.assert_allclose(p[:, :3], k)
    document = json.loads(report.read_text())
    assert document["views_used"] == 8 and len(document["views"]) == 8 and document["rms_px"] < 0.5
    assert yaml.safe_load(camera_info_yaml(calibrate_intrinsics(spec, photo_set(spec, 6)), "wrist"))["camera_name"] == "wrist"


def test_the_cli_refuses_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--intrinsics", str(tmp_path / "missing")]) == 2
    assert "no such file or folder" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert main(["--intrinsics", str(tmp_path / "empty")]) == 2
    assert "no images" in capsys.readouterr().err
    (tmp_path / "broken.png").write_bytes(b"not a png")
    assert main(["--intrinsics", str(tmp_path / "broken.png")]) == 2
    assert "not an image" in capsys.readouterr().err
    assert main(["--intrinsics", str(tmp_path), "--sim"]) == 2
    assert "contradict" in capsys.readouterr().err
    assert main(["--camera-info-out", str(tmp_path / "c.yaml"), "--sim"]) == 2
    assert "--camera-info-out needs --intrinsics" in capsys.readouterr().err
