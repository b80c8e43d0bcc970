"""Hand-eye calibration from (gripper, board) pose pairs: eye-to-hand (a fixed camera, the board on the
gripper) and eye-in-hand (a camera on the wrist, the board fixed on the table).

Each pair is the gripper's pose in the base (forward kinematics of the measured joints) and the board's
pose in the camera (PnP on its corners). Both setups have two rigid unknowns, the camera in its parent
``X`` (the base, or the gripper) and the board in its parent ``B`` (the gripper, or the base), and one
chain per pair, ``board_in_camera_i == inv(X) @ M_i @ B``, where the motion ``M_i`` is the gripper in
the base for eye-to-hand and its inverse (the base in the gripper) for eye-in-hand. So the scores and
the refinement are written once, on that chain; only the closed forms take each setup's own form.

Every closed-form solver OpenCV has is tried. ``cv2.calibrateHandEye`` (Tsai, Park, Horaud, Andreff,
Daniilidis): for eye-in-hand in its native form (gripper in base, board in camera: its "camera to
gripper" is the answer); for eye-to-hand given the inverted gripper poses (base in gripper), which
makes its "camera to gripper" the camera in the base. ``cv2.calibrateRobotWorldHandEye`` (Shah, Li):
for eye-in-hand natively, the board as its "world"; for eye-to-hand with the camera as its "world"
and the board as its "camera". Optionally the best of them seeds a joint least-squares refinement of
both unknowns on the corners' reprojection error (``REPROJECTION``), the maximum-likelihood answer
when corner noise dominates. Each method is scored the same way: the spread of the board pose each
pair implies (``inv(M_i) @ X @ board_in_camera_i``: translation mm and rotation deg, median, max, RMS)
and, where the pairs carry their corners, the RMS reprojection error of every corner through the
method's camera pose and board pose (its mean implied one; the refinement's own). The chosen method
has the smallest reprojection RMS, the one error measured in the sensor's own units; without corners,
the smallest RMS translation spread (which also carries the camera's rotation error through the lever
arm from the camera to the board).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from core.camera_pose import CalibrationSetup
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

    camera_in_parent: the camera in the base (eye-to-hand) or in the gripper (eye-in-hand);
    board_in_parent: the board in the gripper (eye-to-hand) or in the base (eye-in-hand).
    translation_*_mm / rotation_*_deg: per pair, how far the board pose it implies is from the mean
    one (median, max, RMS). reprojection_rms_px: the corners reprojected through the answer and the
    mean board pose (None without corners)."""

    method: str
    camera_in_parent: FloatArray
    board_in_parent: FloatArray
    translation_median_mm: float
    translation_max_mm: float
    translation_rms_mm: float
    rotation_median_deg: float
    rotation_max_deg: float
    reprojection_rms_px: float | None


@dataclass(frozen=True)
class HandEyeResult:
    """The chosen answer (``method``), every method's answer, and the number of pairs used; the two
    unknowns as :class:`MethodResult` names them."""

    setup: CalibrationSetup
    camera_in_parent: FloatArray
    board_in_parent: FloatArray
    method: str
    methods: tuple[MethodResult, ...]
    pairs: int
    failed_methods: tuple[str, ...] = ()

    def by_method(self, name: str) -> MethodResult:
        for result in self.methods:
            if result.method == name:
                return result
        raise KeyError(name)

    def chosen(self) -> MethodResult:
        return self.by_method(self.method)


class EyeToHandResult(HandEyeResult):
    """An eye-to-hand answer: the fixed camera in the robot base, the board in the gripper."""

    @property
    def camera_in_base(self) -> FloatArray:
        return self.camera_in_parent

    @property
    def board_in_gripper(self) -> FloatArray:
        return self.board_in_parent

    def camera_in_world(self, base_in_world: npt.ArrayLike) -> FloatArray:
        """The camera's pose in the world (OpenCV camera -> world, a frame's ``cam_to_world``), given
        the robot base's pose there (``ArmDescription.base_pose``)."""
        return np.asarray(base_in_world, dtype=np.float64) @ self.camera_in_parent


class EyeInHandResult(HandEyeResult):
    """An eye-in-hand answer: the wrist camera in the gripper frame, the board in the robot base."""

    @property
    def camera_in_gripper(self) -> FloatArray:
        return self.camera_in_parent

    @property
    def board_in_base(self) -> FloatArray:
        return self.board_in_parent

    def camera_in_world(self, gripper_in_world: npt.ArrayLike) -> FloatArray:
        """The camera's pose in the world at one arm configuration, given the gripper's pose there."""
        return np.asarray(gripper_in_world, dtype=np.float64) @ self.camera_in_parent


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


def _rts(transforms: Sequence[FloatArray]) -> tuple[list[FloatArray], list[FloatArray]]:
    """OpenCV's form of a list of poses: the rotations and the translations, apart."""
    split = [_rt(np.asarray(t, dtype=np.float64)) for t in transforms]
    return [r for r, _ in split], [t for _, t in split]


def _compose(rotation: npt.ArrayLike, translation: npt.ArrayLike) -> FloatArray:
    out = np.eye(4)
    out[:3, :3] = project_rotation(np.asarray(rotation, dtype=np.float64).reshape(3, 3))
    out[:3, 3] = np.asarray(translation, dtype=np.float64).reshape(3)
    return out


def motion(pair: PosePair, setup: CalibrationSetup) -> FloatArray:
    """``M_i`` of the chain ``board_in_camera_i == inv(X) @ M_i @ B`` (see the module)."""
    return pair.gripper_in_base if setup == "eye_to_hand" else invert(pair.gripper_in_base)


# ---------------------------------------------------------------------------------------- scoring


def implied_boards(pairs: Sequence[PosePair], camera_in_parent: FloatArray,
                   setup: CalibrationSetup = "eye_to_hand") -> list[FloatArray]:
    """The board pose in its parent that each pair implies for this camera pose: the board in the
    gripper (eye-to-hand) or in the base (eye-in-hand)."""
    return [invert(motion(pair, setup)) @ camera_in_parent @ pair.board_in_camera for pair in pairs]


def reprojection_rms_px(pairs: Sequence[PosePair], camera_in_parent: FloatArray, board_in_parent: FloatArray,
                        intrinsics: CameraIntrinsics, setup: CalibrationSetup = "eye_to_hand") -> float | None:
    """RMS pixel distance of the detected corners from the board's corners projected through the chain."""
    errors: list[FloatArray] = []
    camera_inverse = invert(camera_in_parent)
    for pair in pairs:
        if pair.object_points is None or pair.image_points is None:
            return None
        chain = camera_inverse @ motion(pair, setup) @ board_in_parent
        errors.append(_reprojection_errors(chain, pair.object_points, pair.image_points, intrinsics))
    return float(np.sqrt(np.mean(np.concatenate(errors) ** 2)))


def _reprojection_errors(board_in_camera: FloatArray, object_points: FloatArray, image_points: FloatArray,
                         intrinsics: CameraIntrinsics) -> FloatArray:
    points = np.asarray(object_points, dtype=np.float64) @ board_in_camera[:3, :3].T + board_in_camera[:3, 3]
    u = intrinsics.fx * points[:, 0] / points[:, 2] + intrinsics.cx
    v = intrinsics.fy * points[:, 1] / points[:, 2] + intrinsics.cy
    return (np.column_stack([u, v]) - np.asarray(image_points, dtype=np.float64)).reshape(-1)


def score(method: str, pairs: Sequence[PosePair], camera_in_parent: FloatArray,
          intrinsics: CameraIntrinsics | None, board_in_parent: FloatArray | None = None,
          setup: CalibrationSetup = "eye_to_hand") -> MethodResult:
    """A method's answer with the spread of the board poses it implies (see :class:`MethodResult`)."""
    boards = implied_boards(pairs, camera_in_parent, setup)
    board = mean_transform(boards) if board_in_parent is None else board_in_parent
    translation = np.array([np.linalg.norm(b[:3, 3] - board[:3, 3]) for b in boards]) * 1000.0
    rotation = np.array([rotation_angle_deg(b, board) for b in boards])
    reprojection = None if intrinsics is None else reprojection_rms_px(pairs, camera_in_parent, board, intrinsics, setup)
    return MethodResult(
        method=method,
        camera_in_parent=camera_in_parent,
        board_in_parent=board,
        translation_median_mm=float(np.median(translation)),
        translation_max_mm=float(np.max(translation)),
        translation_rms_mm=float(np.sqrt(np.mean(translation**2))),
        rotation_median_deg=float(np.median(rotation)),
        rotation_max_deg=float(np.max(rotation)),
        reprojection_rms_px=reprojection,
    )


# ---------------------------------------------------------------------------------------- solvers


def hand_eye_camera(pairs: Sequence[PosePair], method: int, setup: CalibrationSetup = "eye_to_hand") -> FloatArray:
    """``cv2.calibrateHandEye``: its "gripper to base" is ``inv(M_i)`` (the gripper in the base for
    eye-in-hand, its native form; the base in the gripper for eye-to-hand), its "target to camera" the
    board in the camera, and its "camera to gripper" the camera in its parent."""
    r_g, t_g = _rts([invert(motion(pair, setup)) for pair in pairs])
    r_t, t_t = _rts([pair.board_in_camera for pair in pairs])
    rotation, translation = cv2.calibrateHandEye(r_g, t_g, r_t, t_t, method=method)
    return _compose(rotation, translation)


def robot_world_camera(pairs: Sequence[PosePair], method: int,
                       setup: CalibrationSetup = "eye_to_hand") -> tuple[FloatArray, FloatArray]:
    """``cv2.calibrateRobotWorldHandEye``, which solves ``cam_T_world = cam_T_gripper @ gripper_T_base
    @ base_T_world``. Eye-in-hand natively: the board is its world. Eye-to-hand: the camera is its world
    and the board its camera, ``board_T_camera = board_T_gripper @ gripper_T_base @ base_T_camera``.
    Returns (camera in its parent, board in its parent)."""
    base_in_gripper = [invert(pair.gripper_in_base) for pair in pairs]
    if setup == "eye_in_hand":
        world_in_camera = [np.asarray(pair.board_in_camera, dtype=np.float64) for pair in pairs]
    else:
        world_in_camera = [invert(pair.board_in_camera) for pair in pairs]
    r_w, t_w = _rts(world_in_camera)
    r_b, t_b = _rts(base_in_gripper)
    r_bw, t_bw, r_gc, t_gc = cv2.calibrateRobotWorldHandEye(r_w, t_w, r_b, t_b, method=method)
    base_in_world = _compose(r_bw, t_bw)  # its "base to world": base -> its world
    gripper_in_camera = _compose(r_gc, t_gc)  # its "gripper to camera": gripper -> its camera
    if setup == "eye_in_hand":
        return invert(gripper_in_camera), invert(base_in_world)
    return invert(base_in_world), invert(gripper_in_camera)


def _pose_vector(transform: FloatArray) -> FloatArray:
    rvec, _ = cv2.Rodrigues(transform[:3, :3])
    return np.concatenate([np.asarray(rvec, dtype=np.float64).reshape(3), transform[:3, 3]])


def _pose_from_vector(vector: FloatArray) -> FloatArray:
    rotation, _ = cv2.Rodrigues(np.asarray(vector[:3], dtype=np.float64).reshape(3, 1))
    return _compose(rotation, vector[3:6])


def refine_on_reprojection(pairs: Sequence[PosePair], camera_in_parent: FloatArray, board_in_parent: FloatArray,
                           intrinsics: CameraIntrinsics,
                           setup: CalibrationSetup = "eye_to_hand") -> tuple[FloatArray, FloatArray]:
    """Both unknowns refined together on every corner's reprojection error (Levenberg-Marquardt-like
    trust region, robust to a few bad corners with a soft L1 loss at 1 px)."""
    for pair in pairs:
        if pair.object_points is None or pair.image_points is None:
            raise CalibrationError("the refinement needs every pair's corners")
    motions = [motion(pair, setup) for pair in pairs]

    def residuals(x: FloatArray) -> FloatArray:
        camera_inverse = invert(_pose_from_vector(x[:6]))
        board = _pose_from_vector(x[6:])
        out = []
        for pair, m in zip(pairs, motions, strict=True):
            assert pair.object_points is not None and pair.image_points is not None
            out.append(_reprojection_errors(camera_inverse @ m @ board, pair.object_points, pair.image_points,
                                            intrinsics))
        return np.concatenate(out)

    x0 = np.concatenate([_pose_vector(camera_in_parent), _pose_vector(board_in_parent)])
    solution = least_squares(residuals, x0, loss="soft_l1", f_scale=1.0, x_scale="jac", max_nfev=200)
    return _pose_from_vector(solution.x[:6]), _pose_from_vector(solution.x[6:])


def _selection_key(result: MethodResult) -> float:
    """Reprojection RMS (px) where the corners are known, else the RMS translation spread (mm)."""
    return result.reprojection_rms_px if result.reprojection_rms_px is not None else result.translation_rms_mm


def _solve(pairs: Sequence[PosePair], intrinsics: CameraIntrinsics | None, refine: bool,
           setup: CalibrationSetup) -> tuple[MethodResult, tuple[MethodResult, ...], tuple[str, ...]]:
    """Every method on the pairs, scored; (the chosen one, all of them, the names of those that failed)."""
    if len(pairs) < MIN_PAIRS:
        raise CalibrationError(f"{setup.replace('_', '-')} needs at least {MIN_PAIRS} pose pairs, got {len(pairs)}")
    results: list[MethodResult] = []
    failed: list[str] = []
    for name, flag in (*HAND_EYE_METHODS, *ROBOT_WORLD_METHODS):
        try:
            if (name, flag) in HAND_EYE_METHODS:
                camera = hand_eye_camera(pairs, flag, setup)
            else:
                camera, _ = robot_world_camera(pairs, flag, setup)
        except cv2.error:
            failed.append(name)
            continue
        if np.all(np.isfinite(camera)):
            results.append(score(name, pairs, camera, intrinsics, setup=setup))
        else:
            failed.append(name)
    if not results:
        raise CalibrationError(f"no hand-eye method gave an answer ({', '.join(failed)} failed)")
    has_corners = all(p.object_points is not None and p.image_points is not None for p in pairs)
    if refine and intrinsics is not None and has_corners:
        seed = min(results, key=lambda r: r.translation_rms_mm)
        camera, board = refine_on_reprojection(pairs, seed.camera_in_parent, seed.board_in_parent, intrinsics, setup)
        results.append(score(REFINED_METHOD, pairs, camera, intrinsics, board_in_parent=board, setup=setup))
    return min(results, key=_selection_key), tuple(results), tuple(failed)


def solve_eye_to_hand(pairs: Sequence[PosePair], intrinsics: CameraIntrinsics | None = None, *,
                      refine: bool = True) -> EyeToHandResult:
    """The fixed camera in the base: every OpenCV method on the pairs, scored, and the best one chosen
    (see the module). intrinsics: the camera's, for the reprojection residual and (``refine``) the
    refinement, which also needs every pair's corners."""
    pairs = list(pairs)
    best, results, failed = _solve(pairs, intrinsics, refine, "eye_to_hand")
    return EyeToHandResult("eye_to_hand", best.camera_in_parent, best.board_in_parent, best.method, results,
                           len(pairs), failed)


def solve_eye_in_hand(pairs: Sequence[PosePair], intrinsics: CameraIntrinsics | None = None, *,
                      refine: bool = True) -> EyeInHandResult:
    """The wrist camera in the gripper frame (the frame of the pairs' ``gripper_in_base``), the board
    fixed in the base: as :func:`solve_eye_to_hand`, each method in its eye-in-hand form."""
    pairs = list(pairs)
    best, results, failed = _solve(pairs, intrinsics, refine, "eye_in_hand")
    return EyeInHandResult("eye_in_hand", best.camera_in_parent, best.board_in_parent, best.method, results,
                           len(pairs), failed)
