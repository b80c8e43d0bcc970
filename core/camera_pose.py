"""The camera's measured pose: the file ``pick-console calibrate`` writes and ``--camera-pose FILE`` reads.

A calibration measures the camera against a link of the robot (the base for a fixed camera, the
hand for a wrist camera), never against the world directly, so the file keeps that measurement
(``camera_in_parent``) beside the parent's pose in the world when it was made (``parent_in_world``).
Perception needs ``cam_to_world`` of a fixed camera: the product of the two. A wrist camera's world
pose changes with every joint state, so only a cell with a wrist camera can use such a file.

The file is JSON with a format tag and a version, so a console refuses a file it cannot read instead
of guessing; the residuals and the date travel with the pose so the operator sees how good and how old
it is (the View panel, the recording).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

CAMERA_POSE_FORMAT = "pick-console/camera-pose"
CAMERA_POSE_VERSION = 1

CalibrationSetup = Literal["eye_to_hand", "eye_in_hand"]
"""eye_to_hand: a fixed camera, the board on the gripper (the camera measured in the base).
eye_in_hand: a camera on the wrist, the board fixed on the table (the camera measured in the hand)."""
CALIBRATION_SETUPS: tuple[CalibrationSetup, ...] = get_args(CalibrationSetup)


class CameraPoseError(ValueError):
    """A camera-pose file that cannot be used; the message names the file and what is wrong."""


def _check_transform(matrix: npt.ArrayLike, what: str) -> FloatArray:
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (4, 4):
        raise ValueError(f"{what} must be 4x4, got shape {m.shape}")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"{what} has non-finite entries")
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise ValueError(f"{what}'s last row must be 0 0 0 1")
    rotation = m[:3, :3]
    if not np.allclose(rotation @ rotation.T, np.eye(3), atol=1e-5) or np.linalg.det(rotation) < 0.0:
        raise ValueError(f"{what}'s rotation is not a rotation (orthonormal, determinant +1)")
    return m


@dataclass(frozen=True)
class CameraPose:
    """A measured camera pose, with how it was measured.

    camera_in_parent: 4x4, the OpenCV camera frame (x right, y down, z forward) in ``parent_frame``.
    parent_in_world: 4x4, that frame in the cell's world when the calibration ran.
    residuals: the chosen method's fit (``translation_rms_mm``, ``rotation_median_deg``,
    ``reprojection_rms_px``, ...), for the operator to judge; never used to correct anything.
    """

    setup: CalibrationSetup
    parent_frame: str
    camera_in_parent: FloatArray
    parent_in_world: FloatArray
    method: str
    poses_used: int
    calibrated_at: str
    """ISO 8601, UTC."""
    camera_frame: str = "camera_color_optical_frame"
    residuals: dict[str, float] = field(default_factory=dict)
    source: str = ""
    """Where the calibration ran, in words ("sim seed 900", "ros")."""

    def __post_init__(self) -> None:
        if self.setup not in CALIBRATION_SETUPS:
            raise ValueError(f"setup must be one of {', '.join(CALIBRATION_SETUPS)}, got {self.setup!r}")
        object.__setattr__(self, "camera_in_parent", _check_transform(self.camera_in_parent, "camera_in_parent"))
        object.__setattr__(self, "parent_in_world", _check_transform(self.parent_in_world, "parent_in_world"))
        if not self.parent_frame:
            raise ValueError("parent_frame must be named")
        if self.poses_used < 0:
            raise ValueError("poses_used must be >= 0")

    @property
    def is_fixed(self) -> bool:
        """Whether the camera stays put while the arm moves (eye-to-hand): then ``cam_to_world`` holds."""
        return self.setup == "eye_to_hand"

    @property
    def cam_to_world(self) -> FloatArray:
        """The fixed camera in the world (OpenCV camera -> world), what :class:`core.frames.RGBDFrame` carries."""
        if not self.is_fixed:
            raise CameraPoseError(
                f"an {self.setup} calibration places the camera on {self.parent_frame}, which moves with the arm; "
                "this cell's camera is fixed, so it needs an eye_to_hand calibration")
        return self.parent_in_world @ self.camera_in_parent

    def summary(self) -> str:
        """One line for the operator: when, how, from how many views, and how well it fits."""
        parts = [f"{self.setup.replace('_', '-')} by {self.method} from {self.poses_used} poses"]
        if "reprojection_rms_px" in self.residuals:
            parts.append(f"reprojection {self.residuals['reprojection_rms_px']:.2f} px")
        if "translation_rms_mm" in self.residuals:
            parts.append(f"mount spread {self.residuals['translation_rms_mm']:.2f} mm")
        return f"calibrated {self.calibrated_at[:16].replace('T', ' ')} UTC, " + ", ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": CAMERA_POSE_FORMAT,
            "version": CAMERA_POSE_VERSION,
            "setup": self.setup,
            "parent_frame": self.parent_frame,
            "camera_frame": self.camera_frame,
            "camera_in_parent": [[float(v) for v in row] for row in self.camera_in_parent],
            "parent_in_world": [[float(v) for v in row] for row in self.parent_in_world],
            "method": self.method,
            "poses_used": int(self.poses_used),
            "calibrated_at": self.calibrated_at,
            "residuals": {k: float(v) for k, v in self.residuals.items()},
            "source": self.source,
        }


def utc_now_iso() -> str:
    """Now, as the file's ``calibrated_at`` writes it."""
    return datetime.now(UTC).replace(microsecond=0).isoformat()


def camera_pose_from_dict(document: dict[str, Any], origin: str = "camera pose") -> CameraPose:
    """Parse a camera-pose document; ``origin`` names it in errors (the file's path)."""
    if not isinstance(document, dict):
        raise CameraPoseError(f"{origin}: expected a JSON object")
    if document.get("format") != CAMERA_POSE_FORMAT:
        raise CameraPoseError(
            f"{origin}: not a camera-pose file (format is {document.get('format')!r}, expected {CAMERA_POSE_FORMAT!r}); "
            "write one with pick-console calibrate")
    if document.get("version") != CAMERA_POSE_VERSION:
        raise CameraPoseError(f"{origin}: version {document.get('version')!r}, this console reads version {CAMERA_POSE_VERSION}")
    required = ("setup", "parent_frame", "camera_in_parent", "parent_in_world", "method", "poses_used", "calibrated_at")
    missing = [key for key in required if key not in document]
    if missing:
        raise CameraPoseError(f"{origin}: missing {', '.join(missing)}")
    residuals = document.get("residuals", {})
    if not isinstance(residuals, dict) or not all(
            isinstance(v, (int, float)) and math.isfinite(v) for v in residuals.values()):
        raise CameraPoseError(f"{origin}: residuals must map names to finite numbers")
    try:
        return CameraPose(
            setup=document["setup"],
            parent_frame=str(document["parent_frame"]),
            camera_frame=str(document.get("camera_frame", "camera_color_optical_frame")),
            camera_in_parent=np.asarray(document["camera_in_parent"], dtype=np.float64),
            parent_in_world=np.asarray(document["parent_in_world"], dtype=np.float64),
            method=str(document["method"]),
            poses_used=int(document["poses_used"]),
            calibrated_at=str(document["calibrated_at"]),
            residuals={str(k): float(v) for k, v in residuals.items()},
            source=str(document.get("source", "")),
        )
    except (ValueError, TypeError) as error:
        raise CameraPoseError(f"{origin}: {error}") from None


def load_camera_pose(path: str | Path) -> CameraPose:
    """Read a camera-pose file; :class:`CameraPoseError` names the file and the problem."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise CameraPoseError(f"{path}: cannot read it ({error.strerror or error})") from None
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise CameraPoseError(f"{path}: not JSON ({error})") from None
    return camera_pose_from_dict(document, str(path))


def save_camera_pose(path: str | Path, pose: CameraPose) -> Path:
    """Write ``pose`` to ``path`` atomically (a crash mid-write leaves the old file whole)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(pose.to_dict(), indent=2) + "\n")
    partial.replace(path)
    return path
