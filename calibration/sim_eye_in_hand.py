"""Eye-in-hand calibration in the sim: a camera on the Panda's wrist, a ChArUco board flat on the table.

The wrist camera is rigid on ``panda_hand`` as a RealSense sits on a Panda wrist mount: 6.5 cm off the
hand's axis along its +x, 4 cm along its approach axis (z), looking along the approach, tilted 8
degrees toward the axis so that it looks down past the finger tips, which stay outside its field of
view (:func:`nominal_camera_in_hand`). Each seed moves the true mount by up to ``mount_jitter_m`` per
axis and ``mount_jitter_deg`` about each axis, so every seed has its own truth. The sim renders the
camera from the hand link's pose in pybullet times the true mount (``sim.camera.camera_at``), on the
world's own thread (``SimWorld.run_in_sim``), with the camera's depth noise on (the RGB the corners
come from is the renderer's; ``rgb_noise_std`` adds some as a stress test).

The board is a static body, the textured box of ``calibration.sim``, lying face up on the table in
front of the robot, in no collision. Stations: the camera looks at points near the board's centre
from 0.3-0.45 m, tilted away from straight down about the world's x and y axes (``tilt_deg``, signs
alternating over the stations so that every axis turns both ways) and rolled about its optical axis
(``roll_deg``); a station is kept when the Panda reaches it (``RobotModel`` IK), the whole board
projects inside the image and faces the camera, and the straight joint line to it keeps the gripper
and the camera above the table. The views are planned from the NOMINAL mount: the true one never
reaches the planner or the solver.

Each station: the move (TOPP-RA), a settle, a render, the corners and PnP, the gripper's pose by
forward kinematics of the measured joints; then ``calibration.solve.solve_eye_in_hand`` for the camera
in the gripper frame (``panda_grasptarget``, the frame the arm's kinematics give). The answer is
compared with the truth, the true mount expressed in that frame (both link poses read from pybullet).
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from calibration.board import BoardSpec
from calibration.sim import (
    BOARD_THICKNESS_M,
    GRIPPER_LINK,
    HAND_LINK,
    MIN_HEIGHT_M,
    SETTLE_STEPS,
    SimRunConfig,
    SimRunOutcome,
    alternating_tilt,
    board_centre,
    board_visible,
    body_pose_in_sim,
    create_board_body,
    gripper_in_world,
    link_frame,
    plan_tour,
    pose_errors,
    random_roll,
    reach,
    robot_base_pose,
    rotation_about,
    visit_stations,
    write_board_mesh,
)
from calibration.solve import EyeInHandResult, invert, solve_eye_in_hand
from core.frames import CameraIntrinsics, RGBDFrame
from manipulation.motion import RobotModel
from sim.camera import CameraConfig, camera_at, camera_pose, render
from sim.scene import SceneSpec
from sim.world import SimWorld

FloatArray = npt.NDArray[np.float64]

MOUNT_OFFSET_M = (0.065, 0.0, 0.04)
"""The camera's optical centre in the hand frame: beside the hand (+x), a little along the approach."""
MOUNT_TILT_DEG = 8.0
"""The optical axis turns this far from the approach axis toward it, to look past the finger tips."""
BOARD_CENTRE_XY = (0.50, -0.12)
"""Where the board's centre lies on the table (world x, y): in front of the robot, clear of the tray."""
MAX_TRIES_PER_POSE = 60


def nominal_camera_in_hand() -> FloatArray:
    """The wrist camera (OpenCV frame) in ``panda_hand`` as designed: image x along the hand's y, image y
    (down) toward the fingers (the hand's -x), the optical axis along the approach (z), turned
    :data:`MOUNT_TILT_DEG` toward the hand's axis about the image x axis."""
    mount = np.eye(4)
    mount[:3, :3] = np.column_stack([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @ rotation_about(
        np.array([1.0, 0.0, 0.0]), -MOUNT_TILT_DEG)
    mount[:3, 3] = MOUNT_OFFSET_M
    return mount


@dataclass(frozen=True)
class EyeInHandConfig(SimRunConfig):
    """One sim eye-in-hand run (and :class:`calibration.sim.SimRunConfig`'s fields). mount_jitter_m /
    mount_jitter_deg: the seed moves the true mount by up to this per axis (uniform), so that every seed
    has its own truth. tilt_deg: (min, max) of the view's tilt from straight down about each of the
    world's x and y axes; roll_deg: max roll about the optical axis. distance_m: the camera's distance
    from the point it looks at (min, max). camera: the wrist camera's optics and noise (its pose comes
    from the mount; its noise seed from ``seed``); its depth noise is on by default."""

    mount_jitter_m: float = 0.003
    mount_jitter_deg: float = 1.5
    tilt_deg: tuple[float, float] = (10.0, 30.0)
    roll_deg: float = 45.0
    distance_m: tuple[float, float] = (0.3, 0.45)
    camera: CameraConfig = field(default_factory=lambda: CameraConfig(depth_noise="sensor"))

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.mount_jitter_m < 0.0 or self.mount_jitter_deg < 0.0:
            raise ValueError("the mount's jitter must be >= 0")


@dataclass(frozen=True)
class EyeInHandSimResult(SimRunOutcome):
    """An eye-in-hand run: its calibration and the truth (and :class:`calibration.sim.SimRunOutcome`'s
    fields). truth_camera_in_hand: the true mount (``panda_hand``); truth_camera_in_gripper: the same in
    the frame the answer is in (``parent_frame``). gripper_in_world: that frame's world pose at the end
    of the run (the camera-pose file's parent pose)."""

    config: EyeInHandConfig
    camera: CameraConfig
    calibration: EyeInHandResult
    parent_frame: str
    truth_camera_in_hand: FloatArray
    truth_camera_in_gripper: FloatArray
    truth_board_in_base: FloatArray
    gripper_in_world: FloatArray


def true_camera_in_hand(config: EyeInHandConfig) -> FloatArray:
    """The nominal mount moved by the seed's jitter (see :class:`EyeInHandConfig`)."""
    rng = np.random.default_rng([config.seed, 6133])
    offset = rng.uniform(-config.mount_jitter_m, config.mount_jitter_m, 3)
    angles = rng.uniform(-config.mount_jitter_deg, config.mount_jitter_deg, 3)
    turn = (rotation_about(np.array([1.0, 0.0, 0.0]), angles[0]) @ rotation_about(np.array([0.0, 1.0, 0.0]), angles[1])
            @ rotation_about(np.array([0.0, 0.0, 1.0]), angles[2]))
    mount = nominal_camera_in_hand()
    mount[:3, :3] = mount[:3, :3] @ turn
    mount[:3, 3] += offset
    return mount


def board_on_table(spec: BoardSpec, table_height: float) -> FloatArray:
    """The board's pose (board -> world) lying face up on the table, its centre at
    :data:`BOARD_CENTRE_XY`, its x along the world's x: the board's z (into it) points down."""
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])
    centre = np.array([*BOARD_CENTRE_XY, table_height + BOARD_THICKNESS_M + 0.001])
    pose[:3, 3] = centre - pose[:3, :3] @ board_centre(spec)
    return pose


def place_board(world: SimWorld, spec: BoardSpec, texture_dir: Path) -> int:
    """Add the board to the world as a static body at :func:`board_on_table`; returns its body id."""
    mesh_path = write_board_mesh(spec, texture_dir)
    pose = board_on_table(spec, world.table_height)
    return world.run_in_sim(lambda client, _robot: create_board_body(client, spec, mesh_path, pose, 0.0))


def plan_views(robot: RobotModel, board_in_world: FloatArray, camera_in_gripper: FloatArray,
               intr: CameraIntrinsics, config: EyeInHandConfig, start: FloatArray,
               table_height: float) -> list[FloatArray]:
    """Joint configurations of up to ``config.poses`` stations, in visiting order (see the module).
    camera_in_gripper: the NOMINAL mount in the gripper frame, all the planner knows of the camera."""
    rng = np.random.default_rng([config.seed, 4271])
    spec = config.board
    gripper_in_camera = invert(camera_in_gripper)
    down = robot.gripper_pose(start)[:3, :3] @ camera_in_gripper[:3, :3]  # the camera's heading at home
    down[:, 2] = (0.0, 0.0, -1.0)
    down[:, 0] -= np.dot(down[:, 0], down[:, 2]) * down[:, 2]
    down[:, 0] /= np.linalg.norm(down[:, 0])
    down[:, 1] = np.cross(down[:, 2], down[:, 0])
    centre = board_in_world[:3, :3] @ board_centre(spec) + board_in_world[:3, 3]
    checked = np.array([[0.0, 0.0, 0.0], camera_in_gripper[:3, 3]])  # the finger tips and the camera

    def candidate(index: int, current: FloatArray) -> FloatArray | None:
        look = centre + np.array([*rng.uniform(-0.03, 0.03, 2), 0.0])
        camera = np.eye(4)
        camera[:3, :3] = alternating_tilt(rng, index, config.tilt_deg) @ down @ random_roll(rng, config.roll_deg)
        camera[:3, 3] = look - camera[:3, 2] * rng.uniform(*config.distance_m)
        if not board_visible(spec, board_in_world, camera, intr):
            return None
        return reach(robot, camera @ gripper_in_camera, current, checked, table_height + MIN_HEIGHT_M)

    return plan_tour(config.poses, MAX_TRIES_PER_POSE, start, candidate)


def render_wrist(world: SimWorld, config: CameraConfig, camera_in_hand: FloatArray,
                 capture_index: int) -> tuple[RGBDFrame, FloatArray]:
    """A frame of the wrist camera where the hand is now (its pybullet link pose times the true mount),
    rendered on the world's thread; returns it and the camera pose it was rendered from."""

    def shoot(client: int, robot: int) -> tuple[RGBDFrame, FloatArray]:
        placed = camera_at(config, link_frame(client, robot, HAND_LINK) @ camera_in_hand)
        frame = render(client, placed, None, world.use_egl, world.sim_time_s, capture_index=capture_index)
        return frame, camera_pose(placed)

    return world.run_in_sim(shoot)


def hand_in_gripper(world: SimWorld) -> FloatArray:
    """``panda_hand`` in the gripper frame: a fixed transform of the arm's kinematics (known on any cell)."""
    return world.run_in_sim(
        lambda client, robot: invert(link_frame(client, robot, GRIPPER_LINK)) @ link_frame(client, robot, HAND_LINK))


class WristCamera:
    """A camera riding on the sim's hand, as a cell with a wrist camera streams it (``pick-console ros-sim
    --wrist-camera``). It renders from the hand's pose times the true mount (``mount_in_hand``), and each
    frame carries the pose the cell believes: the hand's pose times ``believed_in_hand`` (a design
    drawing's mount, or an earlier calibration's), as a real cell's tf tree would chain the arm's joint
    states and the mount it was told. Only a calibration finds the true mount."""

    def __init__(self, world: SimWorld, config: CameraConfig, mount_in_hand: FloatArray,
                 believed_in_hand: FloatArray) -> None:
        self.world = world
        self.config = config
        self.mount_in_hand = np.asarray(mount_in_hand, dtype=np.float64).copy()
        self.believed_in_hand = np.asarray(believed_in_hand, dtype=np.float64).copy()
        self._captures = 0

    def capture(self) -> RGBDFrame:
        """A frame from where the hand is now (on the world's thread), carrying the believed pose."""
        self._captures += 1

        def shoot(client: int, robot: int) -> RGBDFrame:
            hand = link_frame(client, robot, HAND_LINK)
            placed = camera_at(self.config, hand @ self.mount_in_hand)
            frame = render(client, placed, None, self.world.use_egl, self.world.sim_time_s,
                           capture_index=self._captures)
            return replace(frame, cam_to_world=hand @ self.believed_in_hand,
                           meta={**frame.meta, "camera_pose": "wrist, believed mount"})

        return self.world.run_in_sim(shoot)


def run_eye_in_hand_calibration(config: EyeInHandConfig) -> EyeInHandSimResult:
    """Build the world, lay the board down, visit the stations, detect, solve, compare with the truth."""
    timing: dict[str, float] = {}
    started = time.perf_counter()
    mount = true_camera_in_hand(config)
    camera = replace(config.camera, noise_seed=config.seed)
    world = SimWorld(SceneSpec(seed=config.seed, num_objects=0), use_egl=config.use_egl)
    try:
        with tempfile.TemporaryDirectory(prefix="charuco-") as texture_dir:
            board_body = place_board(world, config.board, Path(texture_dir))
            world.step(SETTLE_STEPS)
            robot = RobotModel(world.describe_arm())
            base_world = robot_base_pose(world)
            board_world = body_pose_in_sim(world, board_body)
            # The hand-to-gripper transform is the arm's kinematics (known); the mount in it is not.
            start = world.joint_positions()[:7]
            nominal_in_gripper = hand_in_gripper(world) @ nominal_camera_in_hand()
            first, _ = render_wrist(world, camera, mount, 0)
            timing["setup_s"] = time.perf_counter() - started
            t0 = time.perf_counter()
            stations_q = plan_views(robot, board_world, nominal_in_gripper, first.intrinsics, config, start,
                                    world.table_height)
            timing["plan_s"] = time.perf_counter() - t0

            def capture(index: int) -> tuple[RGBDFrame, FloatArray]:
                frame, cam_to_world = render_wrist(world, camera, mount, index)
                return frame, invert(cam_to_world) @ board_world

            visit = visit_stations(world, robot, stations_q, config.board, config.speed_scale, config.rgb_noise_std,
                                   config.seed, capture)
            timing["move_and_capture_s"] = visit.move_and_capture_s
            timing["detect_s"] = visit.detect_s
            t0 = time.perf_counter()
            result = solve_eye_in_hand(visit.pairs, first.intrinsics, refine=config.refine)
            timing["solve_s"] = time.perf_counter() - t0
            gripper_world = gripper_in_world(world)
            hand_world = world.run_in_sim(lambda client, robot_body: link_frame(client, robot_body, HAND_LINK))
            truth_camera = invert(gripper_world) @ hand_world @ mount
            truth_board = invert(base_world) @ board_world
    finally:
        world.close()
    timing["total_s"] = time.perf_counter() - started
    errors = {m.method: pose_errors(m.camera_in_parent, truth_camera) for m in result.methods}
    translation, rotation = pose_errors(result.camera_in_gripper, truth_camera)
    return EyeInHandSimResult(config, camera, result, robot.arm.gripper_frame, mount, truth_camera, truth_board,
                              gripper_world, translation_error_mm=translation, rotation_error_deg=rotation,
                              method_errors=errors, stations=visit.stations, timing_s=timing)
