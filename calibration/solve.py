"""Eye-to-hand calibration: the fixed camera's pose in the robot base frame from (gripper, board) pose pairs.

Each pair is the gripper's pose in the base (forward kinematics of the measured joints) and the board's
pose in the camera (PnP on its corners). The board is rigid on the gripper and the camera rigid on the
base, so ``base_T_gripper_i @ gripper_T_board == base_T_camera @ camera_T_board_i`` for every pair, with
two unknowns: ``base_T_camera`` (what we want) and ``gripper_T_board`` (the mount, a by-product).

Every closed-form solver OpenCV has is tried: ``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff,
Daniilidis) given the inverted gripper poses (base in gripper), which makes its "camera to gripper"
answer the camera in the base; and ``cv2.calibrateRobotWorldHandEye`` (Shah, Li), with the camera as its
"world" and the board as its "camera". Optionally the best of them seeds a joint least-squares refinement
of both unknowns on the corners' reprojection error (``REPROJECTION``), the maximum-likelihood answer
when corner noise dominates. Each method is scored the same way: the spread of the mount each pair
implies (``inv(base_T_gripper_i) @ base_T_camera @ camera_T_board_i``: translation mm and rotation deg,
median, max, RMS) and, where the pairs carry their corners, the RMS reprojection error of every corner
through the method's camera pose and mount (its mean implied mount; the refinement's own). The chosen
method has the smallest reprojection RMS, the one error measured in the sensor's own units; without
corners, the smallest RMS translation spread (which also carries the camera's rotation error through
the lever arm from the camera to the board).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from core.frames import CameraIntrinsics

FloatArray = npt.NDArray[np.float64]

HAND_EYE_METHODS: tuple[tuple[str, int], ...] = (
    ("TSAI", cv2.CALIB_HAND_EYE_TSAI),
    ("PARK", cv2.CALIB_HAND_EYE_PARK),
    ("HORAUD", cv2.CALIB_HAND_EYE_HORAUD),
    ("ANDREFF", cv2.CALIB_HAND_EYE_ANDREFF),
    ("DANIILIDIS", cv2.CALIB_HAND_EYE_DANIILIDIS),
)
ROBOT_WORLD_METHODS: tuple[tuple[str, int], ...] = (
    ("SHAH", cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH),
    ("LI", cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI),
)
REFINED_METHOD = "REPROJECTION"
MIN_PAIRS = 3


class CalibrationError(ValueError):
    """Too few or degenerate pose pairs: no solver gave an answer."""


@dataclass(frozen=True)
class PosePair:
    """One station: the gripper in the robot base (4x4, gripper -> base) and the board in the camera
    (4x4, board -> camera). object_points (N, 3, board frame) and image_points (N, 2, pixels): the
    corners the board pose came from, for the reprojection refinement and its residual (optional)."""

    gripper_in_base: FloatArray
    board_in_camera: FloatArray
    object_points: FloatArray | None = None
    image_points: FloatArray | None = None


@dataclass(frozen=True)
class MethodResult:
    """One solver's answer and how well the pairs agree with it.

    translation_*_mm / rotation_*_deg: per pair, how far the mount it implies is from the mean mount
    (median, max, RMS). reprojection_rms_px: the corners reprojected through the answer and the mean
    mount (None without corners)."""

    method: str
    camera_in_base: FloatArray
    board_in_gripper: FloatArray
    translation_median_mm: float
    translation_max_mm: float
    translation_rms_mm: float
    rotation_median_deg: float
    rotation_max_deg: float
    reprojection_rms_px: float | None


@dataclass(frozen=True)
class EyeToHandResult:
    """The chosen answer (``method``), every method's answer, and the number of pairs used."""

    camera_in_base: FloatArray
    board_in_gripper: FloatArray
    method: str
    methods: tuple[MethodResult, ...]
    pairs: int
    failed_methods: tuple[str, ...] = ()

    def camera_in_world(self, base_in_world: npt.ArrayLike) -> FloatArray:
        """The camera's pose in the world (OpenCV camera -> world, a frame's ``cam_to_world``), given
        the robot base's pose there (``ArmDescription.base_pose``)."""
        return np.asarray(base_in_world, dtype=np.float64) @ self.camera_in_base

    def by_method(self, name: str) -> MethodResult:
        for result in self.methods:
            if result.method == name:
                return result
        raise KeyError(name)


# ---------------------------------------------------------------------------------------- helpers


def invert(transform: npt.ArrayLike) -> FloatArray:
    """Inverse of a rigid 4x4 transform."""
    t = np.asarray(transform, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = t[:3, :3].T
    out[:3, 3] = -t[:3, :3].T @ t[:3, 3]
    return out


def rotation_angle_deg(r_a: npt.ArrayLike, r_b: npt.ArrayLike) -> float:
    """Geodesic angle between two rotations (degrees); atan2 of the axis part and the trace keeps
    small angles exact, where arccos of the trace alone loses them below a few thousandths of a degree."""
    r = np.asarray(r_a, dtype=np.float64)[:3, :3].T @ np.asarray(r_b, dtype=np.float64)[:3, :3]
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return float(np.degrees(np.arctan2(np.linalg.norm(axis), np.trace(r) - 1.0)))


def project_rotation(m: npt.ArrayLike) -> FloatArray:
    """The rotation matrix nearest (Frobenius) to a 3x3 matrix."""
    u, _, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    return u @ np.diag([1.0, 1.0, d]) @ vt


def mean_transform(transforms: Sequence[FloatArray]) -> FloatArray:
    """Chordal mean rotation and mean translation of rigid transforms."""
    out = np.eye(4)
    out[:3, :3] = project_rotation(sum(t[:3, :3] for t in transforms))
    out[:3, 3] = np.mean([t[:3, 3] for t in transforms], axis=0)
    return out


def _rt(transform: FloatArray) -> tuple[FloatArray, FloatArray]:
    return transform[:3, :3].copy(), transform[:3, 3].reshape(3, 1).copy()


def _compose(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = project_rotation(np.asarray(rotation, dtype=np.float64).reshape(3, 3))
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


# ---------------------------------------------------------------------------------------- scoring


def implied_mounts(pairs: Sequence[PosePair], camera_in_base: FloatArray) -> list[FloatArray]:
    """The board-in-gripper transform each pair implies for this camera pose."""
    return [invert(pair.gripper_in_base) @ camera_in_base @ pair.board_in_camera for pair in pairs]


def reprojection_rms_px(
    pairs: Sequence[PosePair], camera_in_base: FloatArray, board_in_gripper: FloatArray, intrinsics: CameraIntrinsics
) -> float | None:
    """RMS pixel distance of the detected corners from the board's corners projected through the chain."""
    errors: list[FloatArray] = []
    base_in_camera = invert(camera_in_base)
    for pair in pairs:
        if pair.object_points is None or pair.image_points is None:
            return None
        chain = base_in_camera @ pair.gripper_in_base @ board_in_gripper
        errors.append(_reprojection_errors(chain, pair.object_points, pair.image_points, intrinsics))
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def _reprojection_errors(board_in_camera: FloatArray, object_points: FloatArray, image_points: FloatArray,
                         intrinsics: CameraIntrinsics) -> FloatArray:
    points = np.asarray(object_points, dtype=np.float64) @ board_in_camera[:3, :3].T + board_in_camera[:3, 3]
    u = intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx
    v = intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy
    return (np.column_stack([u, v]) - np.asarray(image_points, dtype=np.float64)).reshape(-1)


def score(method: str, pairs: Sequence[PosePair], camera_in_base: FloatArray,
          intrinsics: CameraIntrinsics | None, board_in_gripper: FloatArray | None = None) -> MethodResult:
    """A method's answer with the spread of the mounts it implies (see :class:`MethodResult`)."""
    mounts = implied_mounts(pairs, camera_in_base)
    mount = mean_transform(mounts) if board_in_gripper is None else board_in_gripper
    translation = np.array([np.linalg.norm(m[:3, 3] - mount[:3, 3]) for m in mounts]) * 1000.0
    rotation = np.array([rotation_angle_deg(m, mount) for m in mounts])
    reprojection = None if intrinsics is None else reprojection_rms_px(pairs, camera_in_base, mount, intrinsics)
    return MethodResult(
        method=method,
        camera_in_base=camera_in_base,
        board_in_gripper=mount,
        translation_median_mm=float(np.median(translation)),
        translation_max_mm=float(np.max(translation)),
        translation_rms_mm=float(np.sqrt(np.mean(translation**2))),
        rotation_median_deg=float(np.median(rotation)),
        rotation_max_deg=float(np.max(rotation)),
        reprojection_rms_px=reprojection,
    )


# ---------------------------------------------------------------------------------------- solvers


def hand_eye_camera_in_base(pairs: Sequence[PosePair], method: int) -> FloatArray:
    """``cv2.calibrateHandEye`` in the eye-to-hand form: base-in-gripper in, camera-in-base out."""
    base_in_gripper = [_rt(invert(pair.gripper_in_base)) for pair in pairs]
    board_in_camera = [_rt(np.asarray(pair.board_in_camera, dtype=np.float64)) for pair in pairs]
    rotation, translation = cv2.calibrateHandEye(
        [r for r, _ in base_in_gripper], [t for _, t in base_in_gripper],
        [r for r, _ in board_in_camera], [t for _, t in board_in_camera], method=method,
    )
    return _compose(rotation, translation)


def robot_world_camera_in_base(pairs: Sequence[PosePair], method: int) -> tuple[FloatArray, FloatArray]:
    """``cv2.calibrateRobotWorldHandEye`` with the camera as its world and the board as its camera:
    ``board_T_camera = board_T_gripper @ gripper_T_base @ base_T_camera``. Returns (camera in base,
    board in gripper)."""
    camera_in_board = [_rt(invert(pair.board_in_camera)) for pair in pairs]
    base_in_gripper = [_rt(invert(pair.gripper_in_base)) for pair in pairs]
    r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        [r for r, _ in camera_in_board], [t for _, t in camera_in_board],
        [r for r, _ in base_in_gripper], [t for _, t in base_in_gripper], method=method,
    )
    base_in_camera = _compose(r_bw, t_bw)  # its "base to world": base -> camera
    gripper_in_board = _compose(r_gc, t_gc)  # its "gripper to camera": gripper -> board
    return invert(base_in_camera), invert(gripper_in_board)


def _pose_vector(transform: FloatArray) -> FloatArray:
    rvec, _ = cv2.Rodrigues(transform[:3, :3])
    return np.concatenate([np.asarray(rvec, dtype=np.float64).reshape(3), transform[:3, 3]])


def _pose_from_vector(vector: FloatArray) -> FloatArray:
    rotation, _ = cv2.Rodrigues(np.asarray(vector[:3], dtype=np.float64).reshape(3, 1))
    return _compose(rotation, vector[3:6])


def refine_on_reprojection(pairs: Sequence[PosePair], camera_in_base: FloatArray, board_in_gripper: FloatArray,
                           intrinsics: CameraIntrinsics) -> tuple[FloatArray, FloatArray]:
    """Both unknowns refined together on every corner's reprojection error (Levenberg-Marquardt-like
    trust region, robust to a few bad corners with a soft L1 loss at 1 px)."""
    for pair in pairs:
        if pair.object_points is None or pair.image_points is None:
            raise CalibrationError("the refinement needs every pair's corners")

    def residuals(x: FloatArray) -> FloatArray:
        base_in_camera = invert(_pose_from_vector(x[:6]))
        mount = _pose_from_vector(x[6:])
        out = []
        for pair in pairs:
            assert pair.object_points is not None and pair.image_points is not None
            chain = base_in_camera @ pair.gripper_in_base @ mount
            out.append(_reprojection_errors(chain, pair.object_points, pair.image_points, intrinsics))
        return np.concatenate(out)

    x0 = np.concatenate([_pose_vector(camera_in_base), _pose_vector(board_in_gripper)])
    solution = least_squares(residuals, x0, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=200)
    return _pose_from_vector(solution.x[:6]), _pose_from_vector(solution.x[6:])


def _selection_key(result: MethodResult) -> float:
    """Reprojection RMS (px) where the corners are known, else the RMS translation spread (mm)."""
    return result.reprojection_rms_px if result.reprojection_rms_px is not None else result.translation_rms_mm


def solve_eye_to_hand(pairs: Sequence[PosePair], intrinsics: CameraIntrinsics | None = None, *,
                      refine: bool = True) -> EyeToHandResult:
    """Every OpenCV method on the pairs, scored, and the best one chosen (see the module).

    intrinsics: the camera's, for the reprojection residual and (``refine``) the refinement, which
    also needs every pair's corners."""
    pairs = list(pairs)
    if len(pairs) < MIN_PAIRS:
        raise CalibrationError(f"eye-to-hand needs at least {MIN_PAIRS} pose pairs, got {len(pairs)}")
    results: list[MethodResult] = []
    failed: list[str] = []
    for name, flag in HAND_EYE_METHODS:
        try:
            camera_in_base = hand_eye_camera_in_base(pairs, flag)
        except cv2.error:
            failed.append(name)
            continue
        if np.all(np.isfinite(camera_in_base)):
            results.append(score(name, pairs, camera_in_base, intrinsics))
        else:
            failed.append(name)
    for name, flag in ROBOT_WORLD_METHODS:
        try:
            camera_in_base, _ = robot_world_camera_in_base(pairs, flag)
        except cv2.error:
            failed.append(name)
            continue
        if np.all(np.isfinite(camera_in_base)):
            results.append(score(name, pairs, camera_in_base, intrinsics))
        else:
            failed.append(name)
    if not results:
        raise CalibrationError(f"no hand-eye method gave an answer ({', '.join(failed)} failed)")
    has_corners = all(p.object_points is not None and p.image_points is not None for p in pairs)
    if refine and intrinsics is not None and has_corners:
        seed = min(results, key=lambda r: r.translation_rms_mm)
        camera_in_base, mount = refine_on_reprojection(pairs, seed.camera_in_base, seed.board_in_gripper, intrinsics)
        results.append(score(REFINED_METHOD, pairs, camera_in_base, intrinsics, board_in_gripper=mount))
    best = min(results, key=_selection_key)
    return EyeToHandResult(best.camera_in_base, best.board_in_gripper, best.method, tuple(results), len(pairs),
                           tuple(failed))
