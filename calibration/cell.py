"""Calibration of a live cell through its faces: the arm's joint trajectories (``core.arm.Arm``) and the
camera's frames (``core.cell.Camera``), with the same stations, detection and solvers as the sim's: a
fixed camera with the board on the hand (eye-to-hand, :func:`calibrate_cell`), or a wrist camera with
the board on the table (eye-in-hand, :func:`calibrate_cell_eye_in_hand`).
A live cell's arm moves in real time and its frames are stamped with the wall clock (a ROS 2 cell, real or
``pick-console ros-sim``); the in-process sim steps its own clock and has its loop in ``calibration.sim``.

On ROS 2 the faces are the console's (``ros.cell.RosCell`` and its ``RosArm``: FollowJointTrajectory,
``/joint_states``, the camera topics, ``/tf_static``), so whatever drives a pick drives the calibration. The views are
planned from the pose the camera's frames carry now (``/tf_static`` or ``camera/pose``: on a new cell a
rough, hand-measured pose, published with ``pick-console ros-camera-pose``), which only has to put the
board in view; the solver never uses it. Each station: one timed joint line (``time_path``), a settle,
a frame that arrived after the settle began, the joints read after the motion, the gripper's pose by
forward kinematics of the arm's URDF from the measured joints. The result is the camera in the arm's
base; a real cell has no ground truth, so what is reported beside the residuals is how far the answer
moved from the pose the cell had (a bumped camera shows as a large change).

A wrist camera's frames carry its pose as the cell's tf tree chains it (the joints and the mount the cell
was told); that mount and the board as first seen through it place the views, and the answer is the
camera in the gripper frame, reported beside how far it moved from that mount.

Moving in free space above the table needs no collision planner: every line keeps the gripper and the
board :data:`calibration.sim.MIN_HEIGHT_M` above the table (checked before the first goal is sent),
and the controllers' own limits and contact stop apply.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from calibration.board import detect_board
from calibration.sim import SimCalibrationConfig, SimRunConfig, Station, plan_stations
from calibration.sim_eye_in_hand import EyeInHandConfig, plan_views
from calibration.solve import (
    CalibrationError,
    EyeInHandResult,
    EyeToHandResult,
    PosePair,
    invert,
    rotation_angle_deg,
    solve_eye_in_hand,
    solve_eye_to_hand,
)
from core.arm import Arm
from core.cell import Camera
from core.frames import CameraIntrinsics, RGBDFrame
from manipulation.motion import RobotModel, time_path

FloatArray = npt.NDArray[np.float64]
_Solved = TypeVar("_Solved")

SETTLE_S = 0.5
"""Wall time the arm rests at a station before the frame and the joints are taken (the arm's and the
mount's ringing dies out; a frame in flight during the motion is not used)."""


@dataclass(frozen=True)
class CellCalibrationResult:
    """The calibration of a cell through its faces. camera_before: the pose the cell's frames carried before
    (OpenCV camera -> world); base_in_world: the arm's base as ``/tf_static`` gives it."""

    calibration: EyeToHandResult
    stations: tuple[Station, ...]
    camera_before: FloatArray
    base_in_world: FloatArray
    timing_s: dict[str, float]

    @property
    def camera_in_world(self) -> FloatArray:
        return self.calibration.camera_in_world(self.base_in_world)

    @property
    def change_from_before(self) -> tuple[float, float]:
        """(mm, degrees) between the calibrated pose and the pose the cell had."""
        now = self.camera_in_world
        return (float(np.linalg.norm(now[:3, 3] - self.camera_before[:3, 3]) * 1000.0),
                rotation_angle_deg(now, self.camera_before))


def frame_after(camera: Camera, wall_time_s: float, timeout_s: float) -> RGBDFrame:
    """The first frame stamped at or after ``wall_time_s`` (time.time()): a frame taken while the arm
    still moved would pair a board pose with the wrong joints. Camera drivers stamp with the clock of the
    machine they run on, which is this one's (or kept in step with it) on a cell."""
    deadline = time.monotonic() + timeout_s
    while True:
        frame = camera.capture()
        if frame.timestamp_s >= wall_time_s:
            return frame
        if time.monotonic() > deadline:
            raise CalibrationError(
                f"no camera frame stamped after the arm came to rest within {timeout_s:.0f} s (the newest is "
                f"{wall_time_s - frame.timestamp_s:.1f} s older): is the camera's clock this machine's?")
        time.sleep(0.02)


def _visit(arm: Arm, camera: Camera, robot: RobotModel, names: list[str], goals: list[FloatArray],
           config: SimRunConfig, settle_s: float, say: Callable[[str], None],
           stop: threading.Event | None) -> tuple[list[Station], list[PosePair], CameraIntrinsics]:
    """Move to each station, rest, take the joints and a frame that came after the rest began, detect the
    board: the stations' records, the pose pairs where the board was found, and the camera's intrinsics."""
    description = robot.arm
    joints = len(names)
    stations: list[Station] = []
    pairs: list[PosePair] = []
    intrinsics = camera.capture().intrinsics
    for index, goal in enumerate(goals):
        start = arm.joint_positions()[:joints]
        trajectory = time_path(names, np.vstack([start, goal]), robot.max_velocity, robot.max_acceleration,
                               speed_scale=config.speed_scale)
        outcome = arm.follow_trajectory(trajectory, stop=stop)
        if stop is not None and stop.is_set():
            raise CalibrationError(f"stopped at board pose {index + 1} of {len(goals)}: nothing was solved")
        if outcome.status != "succeeded":
            raise CalibrationError(f"the move to board pose {index + 1} failed ({outcome.status}): {outcome.reason}")
        time.sleep(settle_s)
        at_rest = time.time()
        q = arm.joint_positions()[:joints]
        gripper_in_base = invert(description.base_pose) @ robot.gripper_pose(q)
        frame = frame_after(camera, at_rest, timeout_s=10.0)
        intrinsics = frame.intrinsics
        detection = detect_board(config.board, frame)
        stations.append(Station(gripper_in_base, detection, None, None))
        if detection is None:
            say(f"pose {index + 1}/{len(goals)}: board not found")
            continue
        pairs.append(PosePair(gripper_in_base, detection.board_in_camera, detection.object_points,
                              detection.image_points))
        say(f"pose {index + 1}/{len(goals)}: {detection.corner_count} corners, "
            f"{detection.reprojection_error_px:.2f} px")
    return stations, pairs, intrinsics


def _visit_and_solve(arm: Arm, camera: Camera, robot: RobotModel, names: list[str], goals: list[FloatArray],
                     config: SimRunConfig, settle_s: float, say: Callable[[str], None], stop: threading.Event | None,
                     timing: dict[str, float],
                     solve: Callable[[list[PosePair], CameraIntrinsics], _Solved]) -> tuple[list[Station], _Solved]:
    """:func:`_visit` the stations, then ``solve`` the pairs; the seconds each took go into ``timing``."""
    t0 = time.perf_counter()
    stations, pairs, intrinsics = _visit(arm, camera, robot, names, goals, config, settle_s, say, stop)
    timing["move_and_capture_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = solve(pairs, intrinsics)
    timing["solve_s"] = time.perf_counter() - t0
    return stations, result


def calibrate_cell(arm: Arm, camera: Camera, table_height: float, config: SimCalibrationConfig, *,
                   settle_s: float = SETTLE_S, progress: Callable[[str], None] | None = None,
                   stop: threading.Event | None = None) -> CellCalibrationResult:
    """Visit ``config.poses`` stations with the board on the hand, detect it, solve (see the module).
    config: the stations' parameters (seed, poses, board, tilts, distances, speed, refine). stop: set it
    to end the run: the running goal is cancelled (the arm holds where it is) and nothing is solved.
    Raises :class:`calibration.solve.CalibrationError` when a goal fails or too few views are usable."""
    say = progress or (lambda _message: None)
    timing: dict[str, float] = {}
    started = time.perf_counter()
    description = arm.describe_arm()
    robot = RobotModel(description)
    names = list(description.joint_names)
    first = camera.capture()
    t0 = time.perf_counter()
    goals = plan_stations(robot, first.cam_to_world, first.intrinsics, config, arm.joint_positions()[:len(names)],
                          table_height)
    timing["plan_s"] = time.perf_counter() - t0
    if len(goals) < 3:
        raise CalibrationError(f"only {len(goals)} reachable board views in front of the camera (need 3): is the "
                               "camera's rough pose right, and the board on the hand?")
    say(f"{len(goals)} board poses planned from the camera's current pose")
    stations, result = _visit_and_solve(arm, camera, robot, names, goals, config, settle_s, say, stop, timing,
                                        lambda pairs, intr: solve_eye_to_hand(pairs, intr, refine=config.refine))
    timing["total_s"] = time.perf_counter() - started
    return CellCalibrationResult(result, tuple(stations), first.cam_to_world.copy(),
                                np.asarray(description.base_pose, dtype=np.float64).copy(), timing)


@dataclass(frozen=True)
class CellEyeInHandResult:
    """The calibration of a cell's wrist camera through its faces. mount_before: the camera in the gripper
    frame as the cell's frames had it (their pose against the gripper's, at the start); board_seen_at:
    the board in the world as first seen through that mount (what the views were planned around);
    gripper_in_world: the gripper frame at the end of the run (the camera-pose file's parent pose)."""

    calibration: EyeInHandResult
    stations: tuple[Station, ...]
    mount_before: FloatArray
    board_seen_at: FloatArray
    gripper_in_world: FloatArray
    gripper_frame: str
    timing_s: dict[str, float]

    @property
    def change_from_before(self) -> tuple[float, float]:
        """(mm, degrees) between the calibrated mount and the one the cell had."""
        now = self.calibration.camera_in_gripper
        return (float(np.linalg.norm(now[:3, 3] - self.mount_before[:3, 3]) * 1000.0),
                rotation_angle_deg(now, self.mount_before))


def calibrate_cell_eye_in_hand(arm: Arm, camera: Camera, table_height: float, config: EyeInHandConfig, *,
                               settle_s: float = SETTLE_S, progress: Callable[[str], None] | None = None,
                               stop: threading.Event | None = None) -> CellEyeInHandResult:
    """Calibrate a wrist camera against a board lying still in its view (the eye-in-hand setup).

    The mount the cell has now (its frames' pose against the gripper's, by forward kinematics of the
    measured joints: a design drawing's, or an earlier calibration's) and the board as first seen
    through it place the views (``calibration.sim_eye_in_hand.plan_views``); the solver uses neither.
    The board must be in the camera's view where the arm stands at the start. Raises
    :class:`calibration.solve.CalibrationError` as :func:`calibrate_cell` does, and when the board is not
    in the first frame."""
    say = progress or (lambda _message: None)
    timing: dict[str, float] = {}
    started = time.perf_counter()
    description = arm.describe_arm()
    robot = RobotModel(description)
    names = list(description.joint_names)
    time.sleep(settle_s)
    at_rest = time.time()
    start = arm.joint_positions()[:len(names)]
    first = frame_after(camera, at_rest, timeout_s=10.0)
    mount_before = invert(robot.gripper_pose(start)) @ first.cam_to_world
    seen = detect_board(config.board, first)
    if seen is None:
        raise CalibrationError("the board is not in the wrist camera's view where the arm stands now: lay it on the "
                               "table under the camera (or move the arm over it) and run again")
    board_in_world = first.cam_to_world @ seen.board_in_camera
    t0 = time.perf_counter()
    goals = plan_views(robot, board_in_world, mount_before, first.intrinsics, config, start, table_height)
    timing["plan_s"] = time.perf_counter() - t0
    if len(goals) < 3:
        raise CalibrationError(f"only {len(goals)} reachable views of the board (need 3): is the camera's mount "
                               "roughly right, and the board flat within the arm's reach?")
    say(f"{len(goals)} views planned around the board ({seen.corner_count} corners seen from the start)")
    stations, result = _visit_and_solve(arm, camera, robot, names, goals, config, settle_s, say, stop, timing,
                                        lambda pairs, intr: solve_eye_in_hand(pairs, intr, refine=config.refine))
    timing["total_s"] = time.perf_counter() - started
    gripper_now = robot.gripper_pose(arm.joint_positions()[:len(names)])
    return CellEyeInHandResult(result, tuple(stations), mount_before, board_in_world, gripper_now,
                               description.gripper_frame, timing)
