"""Intrinsics calibration from photos of the ChArUco board: the focal lengths, principal point and lens
distortion of a camera that has no factory calibration, written as the ``camera_info`` YAML that ROS
camera drivers load (``camera_info_url``) and ``pick-console --camera ros`` then receives.

Each photo's ChArUco corners (``calibration.board.detect_corners``) and their board points go to
``cv2.calibrateCamera`` with OpenCV's five-coefficient model (plumb_bob in ROS), its sixth-order radial term
k3 held at 0 as ROS's camera_calibration does by default: a board that never reaches the image's corners
leaves k3 free to bend them by pixels, and ordinary lenses need no more than k1 and k2. A planar board fixes
the focal lengths only through its tilt, so the photos must show it tilted different ways, filling the
image in some and reaching its corners in others; the per-photo reprojection error shows which one
disagrees.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from calibration.board import MIN_CORNERS, BoardSpec, detect_corners
from calibration.solve import CalibrationError

FloatArray = npt.NDArray[np.float64]

MIN_VIEWS = 4
"""Fewer usable photos than this leave the focal lengths and the principal point poorly fixed."""
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass(frozen=True)
class IntrinsicsResult:
    """A camera's intrinsics: camera_matrix (3x3), distortion (k1, k2, p1, p2, k3), the RMS reprojection
    error over every corner (pixels), and per photo its corner count and RMS error (None: not used)."""

    width: int
    height: int
    camera_matrix: FloatArray
    distortion: FloatArray
    rms_px: float
    views: tuple[tuple[str, int, float | None], ...]

    @property
    def views_used(self) -> int:
        return sum(1 for _, _, error in self.views if error is not None)


def image_paths(paths: Sequence[Path]) -> list[Path]:
    """The image files named, a folder standing for the images in it (sorted); raises
    :class:`calibration.solve.CalibrationError` for a path that does not exist or holds no image."""
    found: list[Path] = []
    for path in paths:
        if path.is_dir():
            inside = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
            if not inside:
                raise CalibrationError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
            found.extend(inside)
        elif path.is_file():
            found.append(path)
        else:
            raise CalibrationError(f"{path}: no such file or folder")
    return found


def calibrate_intrinsics(spec: BoardSpec, images: Sequence[tuple[str, npt.NDArray[np.uint8]]]) -> IntrinsicsResult:
    """Calibrate from (name, image) pairs, RGB or grayscale, all of one size. Raises
    :class:`calibration.solve.CalibrationError` for mixed sizes or fewer than :data:`MIN_VIEWS` photos with
    :data:`calibration.board.MIN_CORNERS` corners off one line."""
    if not images:
        raise CalibrationError("no images")
    sizes = {image.shape[:2] for _, image in images}
    if len(sizes) > 1:
        raise CalibrationError(f"the images differ in size ({', '.join(f'{w}x{h}' for h, w in sorted(sizes))}): "
                               "one camera, one resolution")
    height, width = images[0][1].shape[:2]
    board = spec.cv_board()
    object_points: list[npt.NDArray[np.float32]] = []
    image_points: list[npt.NDArray[np.float32]] = []
    used: list[int] = []
    counts: list[int] = []
    for index, (_, image) in enumerate(images):
        ids, points = detect_corners(spec, image)
        counts.append(len(ids))
        if len(ids) < MIN_CORNERS or board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
            continue
        object_points.append(spec.corners_m[ids].astype(np.float32).reshape(-1, 1, 3))
        image_points.append(points.astype(np.float32).reshape(-1, 1, 2))
        used.append(index)
    if len(used) < MIN_VIEWS:
        raise CalibrationError(f"{len(used)} of {len(images)} images show the board with {MIN_CORNERS} corners or "
                               f"more, and {MIN_VIEWS} are needed: photograph it whole, tilted different ways")
    rms, matrix, distortion, rvecs, tvecs = cv2.calibrateCamera(object_points, image_points, (width, height),
                                                                 None, None, flags=cv2.CALIB_FIX_K3)
    errors: dict[int, float] = {}
    for index, obj, img, rvec, tvec in zip(used, object_points, image_points, rvecs, tvecs, strict=True):
        projected, _ = cv2.projectPoints(obj, rvec, tvec, matrix, distortion)
        errors[index] = float(np.sqrt(np.mean(np.sum((projected - img).reshape(-1, 2) ** 2, axis=1))))
    views = tuple((name, counts[i], errors.get(i)) for i, (name, _) in enumerate(images))
    return IntrinsicsResult(width, height, np.asarray(matrix, dtype=np.float64),
                            np.asarray(distortion, dtype=np.float64).reshape(-1)[:5], float(rms), views)


def camera_info_yaml(result: IntrinsicsResult, camera_name: str = "camera") -> str:
    """The result as ROS's camera calibration file (``camera_calibration_parsers``' YAML): what a camera
    driver's ``camera_info_url`` points at. No rectification: a monocular camera's is the identity."""
    k = result.camera_matrix

    def matrix(rows: int, cols: int, values: npt.ArrayLike) -> str:
        data = ", ".join(f"{float(v):.9g}" for v in np.asarray(values, dtype=np.float64).reshape(-1))
        return f"\n  rows: {rows}\n  cols: {cols}\n  data: [{data}]"

    projection = [k[0, 0], 0.0, k[0, 2], 0.0, 0.0, k[1, 1], k[1, 2], 0.0, 0.0, 0.0, 1.0, 0.0]
    return (f"image_width: {result.width}\nimage_height: {result.height}\ncamera_name: {camera_name}\n"
            f"camera_matrix:{matrix(3, 3, k.reshape(-1))}\n"
            f"distortion_model: plumb_bob\ndistortion_coefficients:{matrix(1, 5, result.distortion)}\n"
            f"rectification_matrix:{matrix(3, 3, np.eye(3).reshape(-1))}\n"
            f"projection_matrix:{matrix(3, 4, projection)}\n")


def load_image(path: Path) -> npt.NDArray[np.uint8]:
    """An image file as RGB uint8; raises :class:`calibration.solve.CalibrationError` when unreadable."""
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise CalibrationError(f"{path}: not an image OpenCV can read")
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2RGB), dtype=np.uint8)
