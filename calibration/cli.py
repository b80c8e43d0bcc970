"""``pick-console calibrate`` (also ``python -m calibration``): hand-eye calibration from the command line,
in the sim (eye-to-hand or eye-in-hand, against the truth) or on a ROS 2 cell (either setup, through its
controllers and camera topics); the JSON report and, on request, the camera-pose file
(``core.camera_pose``) that the console and the ROS nodes read. ``--intrinsics`` calibrates the lens
from photos of the board instead (``calibration.intrinsics``)."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from calibration.board import BoardSpec
from calibration.solve import rotation_angle_deg
from core.camera_pose import CameraPose, save_camera_pose, utc_now_iso

if TYPE_CHECKING:
    from calibration.cell import CellCalibrationResult, CellEyeInHandResult
    from calibration.sim import SimCalibrationResult, SimRunOutcome
    from calibration.sim_eye_in_hand import EyeInHandSimResult
    from calibration.solve import HandEyeResult

SETUPS = ("eye-to-hand", "eye-in-hand")
BASE_FRAME = "panda_link0"
"""The eye-to-hand answer's parent: the Panda URDF's base link."""

DESCRIPTION = """\
Hand-eye calibration: where is the camera in the robot's base frame (--setup eye-to-hand, a fixed
camera, the default) or in its gripper frame (--setup eye-in-hand, a camera on the wrist)? A ChArUco board
(--board-image writes it to print) is moved through up to --poses views, detected in each RGB frame (PnP
on its corners), and every OpenCV hand-eye method (TSAI, PARK, HORAUD, ANDREFF, DANIILIDIS, SHAH, LI) is
tried plus REPROJECTION, a joint refinement of the camera pose and the board's pose on every corner. The
smallest RMS reprojection error is chosen; --camera-pose-out writes it as the file `pick-console
--camera-pose` and `pick-console ros-camera-pose` read.

--arm ros --camera ros: the cell on ROS 2, the arm driven through its FollowJointTrajectory controller
at --speed-scale. Eye-to-hand: the board fixed to the arm's hand, the views planned from the camera pose
the cell publishes now (a rough one will do). Eye-in-hand: the board lying on the table in the wrist
camera's view from where the arm stands, the views planned around it through the mount the cell's frames
carry now (a design drawing's will do). It reports how far the answer is from that pose or mount.

--intrinsics IMAGE...: the camera's own focal lengths, principal point and lens distortion, from photos
of the board (files, or folders of them) for a camera without a factory calibration; --camera-info-out
writes them as the camera_info YAML a ROS camera driver loads. Do it before the hand-eye calibration.

--sim: a seeded sim cell whose truth is known: the fixed camera's eye and target jittered by the seed
(eye-to-hand, the board on the hand), or a wrist camera whose mount the seed moves (eye-in-hand, the board
on the table). The answer is compared with the truth.
"""

EPILOG = """\
examples:
  pick-console calibrate --board-image board.png                 # print at 100%: 40 mm squares
  pick-console calibrate --arm ros --camera ros --camera-pose-out camera.json --json report.json
  pick-console calibrate --arm ros --camera ros --setup eye-in-hand --camera-pose-out wrist.json
  python -m calibration --sim --seed 900 --poses 15 --json runs/calibration-900.json
  python -m calibration --sim --seed 3 --poses 8 --no-refine     # closed-form methods only
  python -m calibration --sim --setup eye-in-hand --seed 950 --json F --camera-pose-out wrist.json
  pick-console calibrate --intrinsics photos/ --camera-info-out camera.yaml --json intrinsics.json

The sim's JSON holds the setup, translation_error_mm and rotation_error_deg (chosen method against the
truth), every method's residuals and errors, the chosen method, the poses planned and used, each
station's corner count and PnP error, the camera pose estimated and true (4x4, OpenCV camera ->
robot base for eye-to-hand: camera_in_base; -> gripper frame for eye-in-hand: camera_in_gripper), the
board's pose estimated and true, and timings. --camera-pose-out writes the answer as a camera-pose file
(parent panda_link0 and its world pose for eye-to-hand; for eye-in-hand the gripper frame and its world
pose at the end of the run). With --arm ros the JSON has no truth: change_from_before_mm / _deg, the
camera in the base and in the world (eye-in-hand: in the gripper frame, and the mount before), and every
method's residuals. Exit status 0 on a solved
calibration, 1 when it failed (fewer than 3 views usable, a move refused, stopped), 2 on bad arguments
or a cell that does not answer.
"""


def build_parser(prog: str = "python -m calibration") -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sim", action="store_true",
                        help="calibrate a seeded sim cell's camera, whose true pose is known (see above)")
    parser.add_argument("--arm", choices=("ros",), default=None,
                        help="ros: calibrate the cell on ROS 2 (with --camera ros): the arm driven through its "
                             "controllers (FollowJointTrajectory, /joint_states), the board seen by the camera "
                             "topics, as `pick-console --camera ros --arm ros` drives them (either --setup)")
    parser.add_argument("--camera", choices=("ros",), default=None, help="ros: the camera topics (with --arm ros)")
    parser.add_argument("--arm-config", type=Path, default=None, metavar="FILE",
                        help="with --arm ros: YAML naming the arm's controllers, joints and frames (docs/ros.md)")
    parser.add_argument("--speed-scale", type=float, default=None, metavar="S",
                        help="the moves' speed as a share of the joints' velocity limits, in (0, 1] (default 0.5 in "
                             "the sim, 0.25 with --arm ros)")
    parser.add_argument("--board-image", type=Path, default=None, metavar="PNG",
                        help="write the board to print (120 px per 40 mm square: print at 100%%) and exit")
    parser.add_argument("--setup", choices=SETUPS, default="eye-to-hand",
                        help="eye-to-hand: a fixed camera, the board on the hand (default); eye-in-hand: a wrist "
                             "camera, the board on the table")
    parser.add_argument("--seed", type=int, default=0, help="scene, camera jitter and view selection (default 0)")
    parser.add_argument("--poses", type=int, default=15, help="board poses to visit, 3-60 (default 15)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE", help="write the result here (default: stdout only)")
    parser.add_argument("--no-refine", action="store_true", help="skip the joint reprojection refinement")
    parser.add_argument("--camera-jitter", type=float, default=0.05, metavar="M",
                        help="eye-to-hand: how far (m, per axis) the seed moves the camera's eye and target "
                             "(default 0.05)")
    parser.add_argument("--rgb-noise", type=float, default=0.0, metavar="STD",
                        help="add Gaussian noise (grey levels) to each RGB frame before detection, a stress test; "
                             "the sim's camera noises only its depth (default 0)")
    parser.add_argument("--tiny-renderer", action="store_true", help="render with pybullet's CPU renderer, not EGL")
    parser.add_argument("--camera-pose-out", type=Path, default=None, metavar="FILE",
                        help="write the answer as a camera-pose file (core.camera_pose) here")
    parser.add_argument("--intrinsics", type=Path, nargs="+", default=None, metavar="IMAGE",
                        help="calibrate the camera's lens from photos of the board (image files or folders of "
                             "them: 4 or more, the board whole and tilted different ways)")
    parser.add_argument("--camera-info-out", type=Path, default=None, metavar="FILE",
                        help="with --intrinsics: write ROS's camera_info YAML here (a driver's camera_info_url)")
    parser.add_argument("--camera-name", default="camera", help="with --camera-info-out: the camera's name in it")
    return parser


def _matrix(m: npt.NDArray[np.float64]) -> list[list[float]]:
    return [[round(float(v), 9) for v in row] for row in m]


def view_spread(result: SimRunOutcome | CellCalibrationResult | CellEyeInHandResult) -> dict[str, float]:
    """How diverse the used views were: the largest rotation between two gripper poses, the median
    one, and the span of the gripper positions (mm); hand-eye needs rotations about several axes."""
    poses = [s.gripper_in_base for s in result.stations if s.detection is not None]
    angles = [rotation_angle_deg(a, b) for i, a in enumerate(poses) for b in poses[i + 1:]]
    positions = np.array([g[:3, 3] for g in poses]) if poses else np.zeros((1, 3))
    return {
        "max_pairwise_rotation_deg": round(max(angles, default=0.0), 2),
        "median_pairwise_rotation_deg": round(float(np.median(angles)) if angles else 0.0, 2),
        "position_span_mm": round(float(np.linalg.norm(positions.max(0) - positions.min(0))) * 1000.0, 1),
    }


def _millimetres(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    return round(float(np.linalg.norm(a[:3, 3] - b[:3, 3])) * 1000.0, 4)


def result_json(result: SimCalibrationResult | EyeInHandSimResult) -> dict[str, Any]:
    """The JSON document of a sim run, either setup: the fields both share, then the setup's poses."""
    from calibration.sim import SimCalibrationResult

    cal = result.calibration
    used = [s for s in result.stations if s.detection is not None]
    document: dict[str, Any] = {
        "source": "sim",
        "setup": cal.setup,
        "seed": result.config.seed,
        "rgb_noise_std": result.config.rgb_noise_std,
        "translation_error_mm": round(result.translation_error_mm, 4),
        "rotation_error_deg": round(result.rotation_error_deg, 5),
        "method": cal.method,
        "poses_requested": result.config.poses,
        "poses_planned": len(result.stations),
        "poses_used": cal.pairs,
        "methods": methods_json(cal, result.method_errors),
        "failed_methods": list(cal.failed_methods),
        "stations": [
            {
                "corners": None if s.detection is None else s.detection.corner_count,
                "pnp_reprojection_px": None if s.detection is None else round(s.detection.reprojection_error_px, 4),
                "pnp_translation_error_mm": None if s.pnp_translation_error_mm is None else round(s.pnp_translation_error_mm, 4),
                "pnp_rotation_error_deg": None if s.pnp_rotation_error_deg is None else round(s.pnp_rotation_error_deg, 5),
            }
            for s in result.stations
        ],
        "stations_without_board": len(result.stations) - len(used),
        "views": view_spread(result),
    }
    if isinstance(result, SimCalibrationResult):
        document.update({
            "board_mount_error_mm": _millimetres(cal.board_in_parent, result.truth_board_in_gripper),
            "camera_in_base": _matrix(cal.camera_in_parent),
            "truth_camera_in_base": _matrix(result.truth_camera_in_base),
            "board_in_gripper": _matrix(cal.board_in_parent),
            "truth_board_in_gripper": _matrix(result.truth_board_in_gripper),
            "camera": {"eye": list(result.camera.eye), "target": list(result.camera.target),
                       "width": result.camera.width, "height": result.camera.height, "fov_deg": result.camera.fov_deg},
        })
    else:
        document.update({
            "parent_frame": result.parent_frame,
            "board_error_mm": _millimetres(cal.board_in_parent, result.truth_board_in_base),
            "camera_in_gripper": _matrix(cal.camera_in_parent),
            "truth_camera_in_gripper": _matrix(result.truth_camera_in_gripper),
            "truth_camera_in_hand": _matrix(result.truth_camera_in_hand),
            "board_in_base": _matrix(cal.board_in_parent),
            "truth_board_in_base": _matrix(result.truth_board_in_base),
            "camera": {"width": result.camera.width, "height": result.camera.height, "fov_deg": result.camera.fov_deg,
                       "depth_noise": result.camera.depth_noise},
        })
    document["board"] = asdict(result.config.board)
    document["timing_s"] = {k: round(v, 3) for k, v in result.timing_s.items()}
    return document


def methods_json(cal: HandEyeResult, errors: dict[str, tuple[float, float]] | None = None) -> dict[str, Any]:
    """Every method's residuals (and, where the truth is known, its errors against it)."""
    out: dict[str, Any] = {}
    for m in cal.methods:
        row: dict[str, Any] = {}
        if errors is not None:
            row["translation_error_mm"] = round(errors[m.method][0], 4)
            row["rotation_error_deg"] = round(errors[m.method][1], 5)
        row.update({
            "residual_translation_median_mm": round(m.translation_median_mm, 4),
            "residual_translation_max_mm": round(m.translation_max_mm, 4),
            "residual_translation_rms_mm": round(m.translation_rms_mm, 4),
            "residual_rotation_median_deg": round(m.rotation_median_deg, 5),
            "residual_rotation_max_deg": round(m.rotation_max_deg, 5),
            "reprojection_rms_px": None if m.reprojection_rms_px is None else round(m.reprojection_rms_px, 4),
        })
        out[m.method] = row
    return out


def residuals_of(cal: HandEyeResult) -> dict[str, float]:
    """The chosen method's residuals, as a camera-pose file keeps them."""
    chosen = cal.chosen()
    residuals = {"translation_rms_mm": chosen.translation_rms_mm, "rotation_median_deg": chosen.rotation_median_deg}
    if chosen.reprojection_rms_px is not None:
        residuals["reprojection_rms_px"] = chosen.reprojection_rms_px
    return residuals


def camera_pose_of(result: SimCalibrationResult | EyeInHandSimResult) -> CameraPose:
    """The answer as a camera-pose file holds it: the camera in its parent, the parent's world pose
    (the base's; for a wrist camera the gripper's at the end of the run), the chosen method's residuals."""
    from calibration.sim import SimCalibrationResult

    cal = result.calibration
    residuals = residuals_of(cal)
    if isinstance(result, SimCalibrationResult):
        parent_frame, parent_in_world = BASE_FRAME, result.base_in_world
    else:
        parent_frame, parent_in_world = result.parent_frame, result.gripper_in_world
    return CameraPose(setup=cal.setup, parent_frame=parent_frame, camera_in_parent=cal.camera_in_parent,
                      parent_in_world=parent_in_world, method=cal.method, poses_used=cal.pairs,
                      calibrated_at=utc_now_iso(), residuals=residuals, source=f"sim seed {result.config.seed}")


def source_problem(args: argparse.Namespace) -> str | None:
    """Why the source flags cannot be used as given (None when they can)."""
    if args.board_image is not None:
        return None
    ros = args.arm == "ros" or args.camera == "ros"
    if args.intrinsics is not None and (args.sim or ros):
        return "--intrinsics and --sim / --arm ros contradict each other: the lens is calibrated from photos alone"
    if args.camera_info_out is not None and args.intrinsics is None:
        return "--camera-info-out needs --intrinsics"
    if args.intrinsics is not None:
        return None
    if args.sim and ros:
        return "--sim and --arm ros / --camera ros contradict each other: pass one source"
    if not args.sim and not ros:
        return "say which cell to calibrate: --sim, or --arm ros --camera ros (or a lens: --intrinsics IMAGE...)"
    if ros and (args.arm != "ros" or args.camera != "ros"):
        return "--arm ros and --camera ros go together: the board on the arm's hand is seen by the cell's camera"
    if args.arm_config is not None and not ros:
        return "--arm-config needs --arm ros"
    if args.speed_scale is not None and not 0.0 < args.speed_scale <= 1.0:
        return f"--speed-scale must be in (0, 1], got {args.speed_scale}"
    return None


def _calibrate_ros(args: argparse.Namespace) -> int:
    """``--arm ros --camera ros``: calibrate the cell on ROS 2 (``calibration.cell``), print and write the
    answer. Ctrl+C / SIGTERM cancel the arm's goal before the command ends."""
    import signal
    import threading

    from ros import RosUnavailable, require_ros

    try:
        require_ros()
    except RosUnavailable as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from calibration.cell import CellEyeInHandResult, calibrate_cell, calibrate_cell_eye_in_hand
    from calibration.sim import SimCalibrationConfig
    from calibration.sim_eye_in_hand import EyeInHandConfig
    from calibration.solve import CalibrationError
    from core.trajectory import HARDWARE_SPEED_SCALE
    from ros.arm_config import ArmConfigError, load_arm_config
    from ros.cell import ArmUnavailable, CameraStreamError, RosCell
    from ros.launch import default_discovery

    try:
        arm_config = load_arm_config(args.arm_config)
    except ArmConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    default_discovery()
    stop = threading.Event()

    def on_signal(num: int, frame: object) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("stopping the arm", flush=True)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print("Connecting to the cell on ROS 2 (the camera topics, /tf_static and the arm's controllers)...", flush=True)
    try:
        cell = RosCell(arm_config)
    except (ArmUnavailable, CameraStreamError) as exc:
        print(f"error: {exc} (start `pick-console ros-sim --calibration-board` (with --wrist-camera for eye-in-hand), "
              "or the arm's driver and camera)",
              file=sys.stderr)
        return 2
    speed_scale = args.speed_scale if args.speed_scale is not None else HARDWARE_SPEED_SCALE
    progress = lambda line: print(f"  {line}", flush=True)  # noqa: E731
    result: CellCalibrationResult | CellEyeInHandResult
    try:
        if args.setup == "eye-in-hand":
            result = calibrate_cell_eye_in_hand(
                cell.ros_arm, cell, cell.table_height,
                EyeInHandConfig(seed=args.seed, poses=args.poses, board=BoardSpec(), refine=not args.no_refine,
                                speed_scale=speed_scale), progress=progress, stop=stop)
        else:
            result = calibrate_cell(
                cell.ros_arm, cell, cell.table_height,
                SimCalibrationConfig(seed=args.seed, poses=args.poses, board=BoardSpec(), refine=not args.no_refine,
                                     speed_scale=speed_scale), progress=progress, stop=stop)
    except CalibrationError as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    finally:
        cell.ros_arm.stop_motion()
        cell.close()
    cal = result.calibration
    change_mm, change_deg = result.change_from_before
    document: dict[str, Any] = {
        "source": "ros",
        "setup": cal.setup,
        "method": cal.method,
        "poses_requested": args.poses,
        "poses_planned": len(result.stations),
        "poses_used": cal.pairs,
        "methods": methods_json(cal),
        "failed_methods": list(cal.failed_methods),
        "stations": [{"corners": None if s.detection is None else s.detection.corner_count,
                      "pnp_reprojection_px": None if s.detection is None else round(s.detection.reprojection_error_px, 4)}
                     for s in result.stations],
        "views": view_spread(result),
        "change_from_before_mm": round(change_mm, 4),
        "change_from_before_deg": round(change_deg, 5),
    }
    if isinstance(result, CellEyeInHandResult):
        wrist = result
        document |= {
            "gripper_frame": wrist.gripper_frame,
            "camera_in_gripper": _matrix(wrist.calibration.camera_in_gripper),
            "mount_before": _matrix(wrist.mount_before),
            "gripper_in_world": _matrix(wrist.gripper_in_world),
            "board_in_base": _matrix(wrist.calibration.board_in_base),
            "board_seen_at": _matrix(wrist.board_seen_at),
        }
        parent_frame, parent_in_world, before = wrist.gripper_frame, wrist.gripper_in_world, "the mount the cell had"
    else:
        fixed = result
        document |= {
            "camera_in_base": _matrix(cal.camera_in_parent),
            "camera_in_world": _matrix(fixed.camera_in_world),
            "camera_before": _matrix(fixed.camera_before),
            "base_in_world": _matrix(fixed.base_in_world),
            "board_in_gripper": _matrix(cal.board_in_parent),
        }
        parent_frame, parent_in_world, before = arm_config.base_frame, fixed.base_in_world, "the pose the cell had"
    pose = CameraPose(
        setup=cal.setup, parent_frame=parent_frame, camera_frame=arm_config.camera_frame,
        camera_in_parent=cal.camera_in_parent, parent_in_world=parent_in_world, method=cal.method,
        poses_used=cal.pairs, calibrated_at=utc_now_iso(), residuals=residuals_of(cal), source="ros")
    document |= {"board": asdict(BoardSpec()), "timing_s": {k: round(v, 3) for k, v in result.timing_s.items()}}
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(document, indent=2) + "\n")
    if args.camera_pose_out is not None:
        save_camera_pose(args.camera_pose_out, pose)
    chosen = cal.chosen()
    print(f"{cal.method} from {cal.pairs} poses: reprojection "
          + ("n/a" if chosen.reprojection_rms_px is None else f"{chosen.reprojection_rms_px:.3f} px")
          + f"; {change_mm:.1f} mm and {change_deg:.2f} deg from {before}"
          + ("" if args.camera_pose_out is None else f"; written to {args.camera_pose_out}"))
    return 0


def _calibrate_intrinsics(args: argparse.Namespace) -> int:
    """``--intrinsics IMAGE...``: calibrate the lens from photos of the board, print and write the answer."""
    from calibration.intrinsics import calibrate_intrinsics, camera_info_yaml, image_paths, load_image
    from calibration.solve import CalibrationError

    try:
        paths = image_paths(args.intrinsics)
        images = [(str(path), load_image(path)) for path in paths]
    except CalibrationError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"Finding the board in {len(images)} images...", flush=True)
    try:
        result = calibrate_intrinsics(BoardSpec(), images)
    except CalibrationError as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    for name, corners, error_px in result.views:
        print(f"  {name}: {corners} corners" + ("" if error_px is None else f", {error_px:.2f} px"))
    k = result.camera_matrix
    document = {
        "image_width": result.width, "image_height": result.height,
        "camera_matrix": _matrix(k), "distortion_model": "plumb_bob",
        "distortion_coefficients": [round(float(v), 9) for v in result.distortion],
        "rms_px": round(result.rms_px, 4), "views_used": result.views_used,
        "views": [{"image": name, "corners": corners, "rms_px": None if e is None else round(e, 4)}
                  for name, corners, e in result.views],
        "board": asdict(BoardSpec()),
    }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(document, indent=2) + "\n")
    if args.camera_info_out is not None:
        args.camera_info_out.parent.mkdir(parents=True, exist_ok=True)
        args.camera_info_out.write_text(camera_info_yaml(result, args.camera_name))
    print(f"fx {k[0, 0]:.1f} fy {k[1, 1]:.1f} cx {k[0, 2]:.1f} cy {k[1, 2]:.1f} px, distortion "
          + " ".join(f"{v:+.4f}" for v in result.distortion)
          + f"; reprojection {result.rms_px:.3f} px from {result.views_used} of {len(images)} images"
          + ("" if args.camera_info_out is None else f"; written to {args.camera_info_out}"))
    return 0


def main(argv: Sequence[str] | None = None, prog: str = "python -m calibration") -> int:
    args = build_parser(prog).parse_args(argv)
    if not 3 <= args.poses <= 60:
        print("--poses must be between 3 and 60", file=sys.stderr)
        return 2
    if (problem := source_problem(args)) is not None:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.board_image is not None:
        import cv2

        args.board_image.parent.mkdir(parents=True, exist_ok=True)
        board = BoardSpec()
        cv2.imwrite(str(args.board_image), board.image())
        print(f"wrote {args.board_image}: {board.squares_x} x {board.squares_y} squares of "
              f"{board.square_m * 1000:.0f} mm; print it at 100% and check a square with a ruler")
        return 0
    if args.intrinsics is not None:
        return _calibrate_intrinsics(args)
    if args.arm == "ros":
        return _calibrate_ros(args)
    from calibration.solve import CalibrationError

    use_egl = False if args.tiny_renderer else None
    try:
        if args.setup == "eye-in-hand":
            from calibration.sim_eye_in_hand import EyeInHandConfig, run_eye_in_hand_calibration

            result: SimCalibrationResult | EyeInHandSimResult = run_eye_in_hand_calibration(EyeInHandConfig(
                seed=args.seed, poses=args.poses, board=BoardSpec(), refine=not args.no_refine,
                rgb_noise_std=args.rgb_noise, use_egl=use_egl,
                **({} if args.speed_scale is None else {"speed_scale": args.speed_scale})))
        else:
            from calibration.sim import SimCalibrationConfig, run_sim_calibration

            result = run_sim_calibration(SimCalibrationConfig(
                seed=args.seed, poses=args.poses, board=BoardSpec(), refine=not args.no_refine,
                camera_jitter_m=args.camera_jitter, rgb_noise_std=args.rgb_noise, use_egl=use_egl,
                **({} if args.speed_scale is None else {"speed_scale": args.speed_scale})))
    except CalibrationError as error:
        print(f"calibration failed: {error}", file=sys.stderr)
        return 1
    document = result_json(result)
    text = json.dumps(document, indent=2)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    if args.camera_pose_out is not None:
        save_camera_pose(args.camera_pose_out, camera_pose_of(result))
    print(f"seed {args.seed} ({args.setup}): {document['method']} from {document['poses_used']} poses: "
          f"{document['translation_error_mm']:.3f} mm, {document['rotation_error_deg']:.4f} deg "
          f"({document['timing_s']['total_s']:.1f} s)")
    for name, m in document["methods"].items():
        reprojection = m["reprojection_rms_px"]
        print(f"  {name:<12} error {m['translation_error_mm']:8.3f} mm {m['rotation_error_deg']:8.4f} deg   "
              f"residual rms {m['residual_translation_rms_mm']:7.3f} mm, median {m['residual_rotation_median_deg']:.4f} deg"
              + ("" if reprojection is None else f", reprojection {reprojection:.3f} px"))
    return 0
