"""The ChArUco calibration board: its spec, its printable image, and its detection and pose in an RGB frame.

Board frame (OpenCV's): origin at the outer corner of the top-left square, x along the squares_x
columns, y along the squares_y rows (down the printed image), z = x cross y, into the board (away from
whoever looks at the printed face). The image of :meth:`BoardSpec.image` has a white margin of
``margin_m`` around the squares, ``pixels_per_square`` pixels per square, so that a pixel maps to board
metres exactly (:meth:`BoardSpec.pixel_to_board`); the sim textures its board with that image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from core.frames import CameraIntrinsics, RGBDFrame

FloatArray = npt.NDArray[np.float64]

MIN_CORNERS = 6
"""Fewer ChArUco corners than this give no pose (PnP on a plane wants a few more than four)."""


@dataclass(frozen=True)
class BoardSpec:
    """A ChArUco board. squares_y should be odd: OpenCV 4.6 changed the pattern of boards with an
    even number of rows, and a mismatch is silent (markers found, no corners)."""

    squares_x: int = 7
    squares_y: int = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: str = "DICT_4X4_50"
    margin_m: float = 0.01
    pixels_per_square: int = 120

    def __post_init__(self) -> None:
        if self.squares_x < 3 or self.squares_y < 3:
            raise ValueError("a ChArUco board needs at least 3 x 3 squares")
        if not 0.0 < self.marker_m < self.square_m:
            raise ValueError("the marker must be smaller than the square")
        if not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"unknown aruco dictionary {self.dictionary!r}")
        if self.margin_m < 0.0 or self.pixels_per_square < 20:
            raise ValueError("margin must be >= 0 and pixels_per_square >= 20")

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height of the squares' area (m), without the margin."""
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def margin_px(self) -> int:
        return round(self.margin_m / self.square_m * self.pixels_per_square)

    @property
    def metres_per_pixel(self) -> float:
        return self.square_m / self.pixels_per_square

    def cv_board(self) -> cv2.aruco.CharucoBoard:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)

    def image(self) -> npt.NDArray[np.uint8]:
        """The printable board, grayscale uint8, margin included: (H, W) =
        (squares_y * pps + 2 margin, squares_x * pps + 2 margin) pixels."""
        pps, margin = self.pixels_per_square, self.margin_px
        size = (self.squares_x * pps + 2 * margin, self.squares_y * pps + 2 * margin)
        return np.asarray(self.cv_board().generateImage(size, marginSize=margin, borderBits=1), dtype=np.uint8)

    def pixel_to_board(self, uv: npt.ArrayLike) -> FloatArray:
        """Pixel coordinates of :meth:`image` (OpenCV: integer pixel centres) -> board (x, y) metres."""
        uv = np.asarray(uv, dtype=np.float64)
        return (uv + 0.5 - self.margin_px) * self.metres_per_pixel

    def board_to_pixel(self, xy: npt.ArrayLike) -> FloatArray:
        """Board (x, y) metres -> pixel coordinates of :meth:`image`."""
        return np.asarray(xy, dtype=np.float64) / self.metres_per_pixel + self.margin_px - 0.5

    @property
    def corners_m(self) -> FloatArray:
        """The inner (ChArUco) corners in the board frame, (N, 3), in id order."""
        return np.asarray(self.cv_board().getChessboardCorners(), dtype=np.float64).reshape(-1, 3)


@dataclass(frozen=True)
class BoardDetection:
    """The board found in an image: its pose (4x4, board -> camera), the corners used (ids, their
    board points (N, 3) and pixels (N, 2)), and the RMS reprojection error of the pose (pixels)."""

    board_in_camera: FloatArray
    corner_count: int
    reprojection_error_px: float
    ids: npt.NDArray[np.int32]
    object_points: FloatArray
    image_points: FloatArray


def detect_corners(spec: BoardSpec, rgb: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.int32], FloatArray]:
    """ChArUco corner ids (N,) and sub-pixel image points (N, 2) in an RGB (or grayscale) image."""
    gray = rgb if rgb.ndim == 2 else cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    parameters = cv2.aruco.DetectorParameters()
    parameters.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.CharucoDetector(spec.cv_board(), cv2.aruco.CharucoParameters(), parameters)
    corners, ids, _, _ = detector.detectBoard(gray)
    if ids is None or corners is None or len(ids) == 0:
        return np.zeros(0, dtype=np.int32), np.zeros((0, 2))
    return np.asarray(ids, dtype=np.int32).reshape(-1), np.asarray(corners, dtype=np.float64).reshape(-1, 2)


def board_pose(spec: BoardSpec, ids: npt.ArrayLike, image_points: npt.ArrayLike, intrinsics: CameraIntrinsics,
               min_corners: int = MIN_CORNERS) -> BoardDetection | None:
    """The board's pose from detected corners by ``cv2.solvePnP`` (IPPE for a first guess on the plane,
    then iterative Levenberg-Marquardt refinement); None with fewer than ``min_corners`` corners or
    when they are collinear."""
    ids_arr = np.asarray(ids, dtype=np.int32).reshape(-1)
    points = np.asarray(image_points, dtype=np.float64).reshape(-1, 2)
    if len(ids_arr) < min_corners:
        return None
    board = spec.cv_board()
    if board.checkCharucoCornersCollinear(ids_arr.reshape(-1, 1)):
        return None
    object_points = spec.corners_m[ids_arr]
    camera = intrinsics.matrix
    distortion = np.zeros(5)
    ok, rvec, tvec = cv2.solvePnP(object_points, points, camera, distortion, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(object_points, points, camera, distortion, rvec, tvec)
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, camera, distortion)
    error = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - points) ** 2, axis=1))))
    rotation, _ = cv2.Rodrigues(rvec)
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(tvec, dtype=np.float64).reshape(3)
    return BoardDetection(pose, len(ids_arr), error, ids_arr, object_points, points)


def detect_board(spec: BoardSpec, frame: RGBDFrame, min_corners: int = MIN_CORNERS) -> BoardDetection | None:
    """The board's pose in a frame's camera (intrinsics from the frame, no distortion); None when
    fewer than ``min_corners`` corners are found."""
    ids, points = detect_corners(spec, frame.rgb)
    return board_pose(spec, ids, points, frame.intrinsics, min_corners)
