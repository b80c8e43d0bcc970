"""The RGB-D frame: what any camera (the sim's, later a real one) hands to perception."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels (OpenCV convention)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> npt.NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @staticmethod
    def from_fov(width: int, height: int, vertical_fov_deg: float) -> CameraIntrinsics:
        fy = 0.5 * height / np.tan(np.deg2rad(vertical_fov_deg) / 2.0)
        return CameraIntrinsics(width, height, float(fy), float(fy), width / 2.0, height / 2.0)


@dataclass
class RGBDFrame:
    """One RGB-D capture.

    rgb: (H, W, 3) uint8. depth: (H, W) float32 metric depth along the camera z axis; NaN or 0 where
    unknown. cam_to_world: 4x4 (OpenCV camera frame -> world). segmentation: (H, W) int32 ground-truth
    object ids where the source knows them (the sim does; a real camera does not), -1 for background.
    """

    rgb: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.float32]
    intrinsics: CameraIntrinsics
    cam_to_world: npt.NDArray[np.float64]
    segmentation: npt.NDArray[np.int32] | None = None
    timestamp_s: float = 0.0
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        h, w = self.depth.shape[:2]
        if self.rgb.shape[:2] != (h, w):
            raise ValueError(f"rgb {self.rgb.shape[:2]} and depth {(h, w)} differ in size")
        if (self.intrinsics.width, self.intrinsics.height) != (w, h):
            raise ValueError("intrinsics size does not match the image size")
        if self.cam_to_world.shape != (4, 4):
            raise ValueError("cam_to_world must be 4x4")

    @property
    def camera_position(self) -> npt.NDArray[np.float64]:
        return self.cam_to_world[:3, 3].copy()
