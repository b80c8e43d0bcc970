"""Eye-to-hand calibration in the sim: a ChArUco board on the Panda's hand, seen by the fixed camera.

The board is a thin box whose front face carries :meth:`calibration.board.BoardSpec.image` as a texture
(a mesh with its own UVs, so a texel maps to board metres exactly), held on the hand by a fixed
constraint and kept out of every collision. Its mount (the board in the gripper frame, ``mount``)
puts the board in the plane of the gripper's approach (z) and closing (y) axes, beyond the finger
tips, its printed face toward the gripper's +x.

Stations: board centres on rays of the camera's view at 0.5-0.8 m, each board turned to face the
camera, then tilted about both of its in-plane axes (``tilt_deg``, alternating signs so that every
axis is excited) and rolled about its normal; kept when the Panda reaches it (``RobotModel`` IK from
the arm's URDF), the whole board projects inside the image and faces the camera. The views are chosen
from the camera's nominal pose (the cell's default camera, before the seed's jitter: what an operator
knows roughly); neither that nor the true pose reaches the solver. The arm moves between stations on straight joint lines timed by TOPP-RA (``time_path``), checked
sample by sample to keep the gripper and the board above the table and the tray: free space above the
table needs no collision planner (no twin check, no OMPL), which a cell with obstacles there would.

Each station: the trajectory, a settle, a capture (the sim applies its depth noise only; the RGB the
corners come from is the renderer's), the corners and PnP, and the gripper's pose by forward
kinematics of the measured joints. The answer is compared with the ground truth (where the world
renders from, ``SimWorld.true_camera_pose``, and the robot's base pose in pybullet). The board mesh,
the view and path checks, the moves and the detection are shared with ``calibration.sim_eye_in_hand``.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from calibration.board import BoardDetection, BoardSpec, detect_board
from calibration.solve import EyeToHandResult, PosePair, invert, rotation_angle_deg, solve_eye_to_hand
from core.frames import CameraIntrinsics, RGBDFrame
from core.geometry import opengl_view_to_cam_to_world, pose_from_xyzw, pose_to_xyzw
from manipulation.motion import RobotModel, time_path
from sim.camera import CameraConfig
from sim.scene import SceneSpec
from sim.world import SimWorld

FloatArray = npt.NDArray[np.float64]

HAND_LINK = 8
"""pybullet link index of ``panda_hand`` (the constraint's parent; the mount is given in the gripper frame)."""
GRIPPER_LINK = 11
BOARD_THICKNESS_M = 0.004
BOARD_MASS_KG = 0.05
BOARD_OFFSET_M = 0.03
"""The board's squares start this far beyond the gripper frame's origin (between the finger tips), along +z."""
MIN_HEIGHT_M = 0.12
"""Gripper and board corners stay this high above the table on every path (above the tray's walls)."""
SETTLE_STEPS = 120
IMAGE_MARGIN_PX = 30
"""Planned views keep the board's outline this far inside the image: the nominal camera is a few cm off."""
NOMINAL_CAMERA = CameraConfig()
"""The camera as the operator knows it before calibrating: the cell's default, which the seed's jitter moves."""
MAX_TRIES_PER_POSE = 40
MAX_FACING_DEG = 55.0
"""A view keeps the board's normal within this of the line of sight to its centre."""


@dataclass(frozen=True)
class SimRunConfig:
    """What every sim calibration run (either setup) takes. seed: the scene, the truth's jitter and the
    stations. poses: how many stations (at most 15 is the target). speed_scale: of the arm's limits on
    the moves. refine: run the reprojection refinement. use_egl: as ``SimWorld``'s. rgb_noise_std:
    Gaussian noise (grey levels) added to each frame's RGB before detection, a stress test: the sim's
    camera itself noises the depth only."""

    seed: int = 0
    poses: int = 15
    board: BoardSpec = field(default_factory=BoardSpec)
    speed_scale: float = 0.5
    refine: bool = True
    use_egl: bool | None = None
    rgb_noise_std: float = 0.0

    def __post_init__(self) -> None:
        if not 3 <= self.poses <= 60:
            raise ValueError("poses must be in [3, 60]")
        if self.rgb_noise_std < 0.0:
            raise ValueError("rgb_noise_std must be >= 0")


@dataclass(frozen=True)
class SimCalibrationConfig(SimRunConfig):
    """One sim eye-to-hand run (and :class:`SimRunConfig`'s fields). camera_jitter_m: the seed moves the
    camera's eye and target by up to this on each axis, so that every seed has its own ground truth.
    tilt_deg: (min, max) tilt about each in-plane board axis; roll_deg: max roll about the normal.
    distance_m: board centre's distance from the camera (min, max). camera: the fixed camera to
    calibrate instead of the seed's jittered one (a benchmark's deliberately perturbed camera); the
    stations are planned from the nominal camera either way."""

    camera_jitter_m: float = 0.05
    tilt_deg: tuple[float, float] = (15.0, 35.0)
    roll_deg: float = 40.0
    distance_m: tuple[float, float] = (0.5, 0.8)
    camera: CameraConfig | None = None


@dataclass(frozen=True)
class Station:
    """One captured view: the gripper in the base (FK of the measured joints), the detection (None
    when the board was not found) and the PnP pose's error against the sim's truth."""

    gripper_in_base: FloatArray
    detection: BoardDetection | None
    pnp_translation_error_mm: float | None
    pnp_rotation_error_deg: float | None


@dataclass(frozen=True, kw_only=True)
class SimRunOutcome:
    """What every sim calibration run reports: the chosen method's errors against the truth (mm, deg),
    every method's (by name), each station's record, and timings (s)."""

    translation_error_mm: float
    rotation_error_deg: float
    method_errors: dict[str, tuple[float, float]]
    stations: tuple[Station, ...]
    timing_s: dict[str, float]


@dataclass(frozen=True)
class SimCalibrationResult(SimRunOutcome):
    """An eye-to-hand run: its calibration and the truth (and :class:`SimRunOutcome`'s fields).
    base_in_world: the robot's base link in the world (``robot_base_pose``), the camera-pose file's
    parent pose."""

    config: SimCalibrationConfig
    camera: CameraConfig
    calibration: EyeToHandResult
    truth_camera_in_base: FloatArray
    truth_board_in_gripper: FloatArray
    base_in_world: FloatArray


def board_mount(spec: BoardSpec) -> FloatArray:
    """The board frame in the gripper frame: board x along gripper z (away from the hand), board y along
    gripper y, so the board's z (into the board) is the gripper's -x and its face looks along +x."""
    mount = np.eye(4)
    mount[:3, :3] = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    mount[:3, 3] = (0.0, -spec.size_m[1] / 2.0, BOARD_OFFSET_M)
    return mount


def board_centre(spec: BoardSpec) -> FloatArray:
    w, h = spec.size_m
    return np.array([w / 2.0, h / 2.0, 0.0])


def board_outline(spec: BoardSpec) -> FloatArray:
    """The four outer corners of the board (margin included), board frame, (4, 3)."""
    w, h = spec.size_m
    m = spec.margin_m
    return np.array([[-m, -m, 0.0], [w + m, -m, 0.0], [w + m, h + m, 0.0], [-m, h + m, 0.0]])


def jittered_camera(seed: int, jitter_m: float, base: CameraConfig | None = None) -> CameraConfig:
    """The default camera with its eye and target moved by up to ``jitter_m`` per axis (seeded)."""
    base = base or CameraConfig()
    rng = np.random.default_rng([seed, 7411])
    eye = np.asarray(base.eye) + rng.uniform(-jitter_m, jitter_m, 3)
    target = np.asarray(base.target) + rng.uniform(-jitter_m, jitter_m, 3)
    return replace(base, eye=tuple(float(v) for v in eye), target=tuple(float(v) for v in target))


# ---------------------------------------------------------------------------------------- the board body


def board_obj(spec: BoardSpec) -> str:
    """The board as Wavefront OBJ text: a box whose front face (z = 0, normal -z) carries the whole
    image (OBJ's texture v runs up the image), the other faces a white texel of the margin. A file,
    not ``createVisualShape(vertices=...)``: the EGL renderer draws only meshes it loads from files."""
    w, h = spec.size_m
    m, t = spec.margin_m, BOARD_THICKNESS_M
    x0, x1, y0, y1 = -m, w + m, -m, h + m
    white = (0.2 * m / (w + 2 * m) + 1e-4, 1.0 - 0.2 * m / (h + 2 * m) - 1e-4)
    lines = ["# ChArUco board: front face textured, board frame of calibration.board", "mtllib charuco.mtl",
             "usemtl board"]
    faces: list[str] = []
    count = 0

    def quad(corners: list[tuple[float, float, float]], normal: tuple[float, float, float],
             uv: list[tuple[float, float]]) -> None:
        nonlocal count
        for (x, y, z), (tu, tv) in zip(corners, uv, strict=True):
            lines.append(f"v {x:.6f} {y:.6f} {z:.6f}")
            lines.append(f"vt {tu:.6f} {tv:.6f}")
        lines.append(f"vn {normal[0]:.1f} {normal[1]:.1f} {normal[2]:.1f}")
        n = count // 4 + 1
        a, b, c, d = (count + i + 1 for i in range(4))
        for tri in ((a, b, c), (a, c, d), (a, c, b), (a, d, c)):  # both windings: no face culled
            faces.append("f " + " ".join(f"{i}/{i}/{n}" for i in tri))
        count += 4

    def face_uv(x: float, y: float) -> tuple[float, float]:
        return (x - x0) / (x1 - x0), 1.0 - (y - y0) / (y1 - y0)

    front = [(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)]
    quad(front, (0.0, 0.0, -1.0), [face_uv(x, y) for x, y, _ in front])
    plain = [white] * 4
    quad([(x0, y0, t), (x1, y0, t), (x1, y1, t), (x0, y1, t)], (0.0, 0.0, 1.0), plain)
    quad([(x0, y0, 0.0), (x1, y0, 0.0), (x1, y0, t), (x0, y0, t)], (0.0, -1.0, 0.0), plain)
    quad([(x0, y1, 0.0), (x1, y1, 0.0), (x1, y1, t), (x0, y1, t)], (0.0, 1.0, 0.0), plain)
    quad([(x0, y0, 0.0), (x0, y1, 0.0), (x0, y1, t), (x0, y0, t)], (-1.0, 0.0, 0.0), plain)
    quad([(x1, y0, 0.0), (x1, y1, 0.0), (x1, y1, t), (x1, y0, t)], (1.0, 0.0, 0.0), plain)
    return "\n".join([*lines, *faces]) + "\n"


def write_board_mesh(spec: BoardSpec, directory: Path) -> Path:
    """The board's texture, material and OBJ (:func:`board_obj`) written to ``directory``; returns the
    OBJ's path. The texture comes with the mesh's material: the EGL plugin keeps textures of its own,
    and an id from p.loadTexture given to changeVisualShape shows another body's texture there."""
    cv2.imwrite(str(directory / "charuco.png"), cv2.cvtColor(spec.image(), cv2.COLOR_GRAY2BGR))
    mesh_path = directory / "charuco.obj"
    mesh_path.write_text(board_obj(spec))
    (directory / "charuco.mtl").write_text("newmtl board\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd charuco.png\n")
    return mesh_path


def create_board_body(client: int, spec: BoardSpec, mesh_path: Path, board_in_world: FloatArray,
                      mass_kg: float) -> int:
    """The board as a pybullet body at ``board_in_world`` (mass 0: static), in no collision."""
    w, h = spec.size_m
    visual = p.createVisualShape(p.GEOM_MESH, fileName=str(mesh_path), physicsClientId=client)
    collision = p.createCollisionShape(
        p.GEOM_BOX, halfExtents=[w / 2 + spec.margin_m, h / 2 + spec.margin_m, BOARD_THICKNESS_M / 2],
        collisionFramePosition=[w / 2, h / 2, BOARD_THICKNESS_M / 2], physicsClientId=client)
    position, quat = pose_to_xyzw(board_in_world)
    body = p.createMultiBody(mass_kg, collision, visual, list(position), list(quat), physicsClientId=client)
    p.setCollisionFilterGroupMask(body, -1, 0, 0, physicsClientId=client)
    return body


def attach_board(world: SimWorld, spec: BoardSpec, texture_dir: Path) -> int:
    """Add the board to the world, fixed to the hand at :func:`board_mount`; returns its body id."""
    mesh_path = write_board_mesh(spec, texture_dir)
    mount = board_mount(spec)

    def build(client: int, robot: int) -> int:
        gripper = link_frame(client, robot, GRIPPER_LINK)
        body = create_board_body(client, spec, mesh_path, gripper @ mount, BOARD_MASS_KG)
        hand_com = _link_com(client, robot, HAND_LINK)
        in_hand = invert(hand_com) @ gripper @ mount
        frame_position, frame_quat = pose_to_xyzw(in_hand)
        constraint = p.createConstraint(robot, HAND_LINK, body, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0],
                                        list(frame_position), [0.0, 0.0, 0.0], list(frame_quat), [0.0, 0.0, 0.0, 1.0],
                                        physicsClientId=client)
        p.changeConstraint(constraint, maxForce=2000.0, physicsClientId=client)
        return body

    return world.run_in_sim(build)


def link_frame(client: int, robot: int, link: int) -> FloatArray:
    """A link's URDF frame in the world, as pybullet has it now."""
    state = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=client)
    return pose_from_xyzw(state[4], state[5])


def _link_com(client: int, robot: int, link: int) -> FloatArray:
    state = p.getLinkState(robot, link, computeForwardKinematics=True, physicsClientId=client)
    return pose_from_xyzw(state[0], state[1])


def body_pose_in_sim(world: SimWorld, body: int) -> FloatArray:
    def read(client: int, _robot: int) -> FloatArray:
        position, quat = p.getBasePositionAndOrientation(body, physicsClientId=client)
        return pose_from_xyzw(position, quat)

    return world.run_in_sim(read)


def robot_base_pose(world: SimWorld) -> FloatArray:
    """The robot's base link frame in the world (pybullet reports the base's inertial frame; the URDF
    frame is that times the inverse of the link's inertial offset)."""

    def read(client: int, robot: int) -> FloatArray:
        position, quat = p.getBasePositionAndOrientation(robot, physicsClientId=client)
        info = p.getDynamicsInfo(robot, -1, physicsClientId=client)
        return pose_from_xyzw(position, quat) @ invert(pose_from_xyzw(info[3], info[4]))

    return world.run_in_sim(read)


# ---------------------------------------------------------------------------------------- stations


def rotation_about(axis: FloatArray, angle_deg: float) -> FloatArray:
    r, _ = cv2.Rodrigues(np.asarray(axis, dtype=np.float64).reshape(3, 1) * np.radians(angle_deg))
    return np.asarray(r, dtype=np.float64)


def facing_board_pose(centre_world: FloatArray, camera_position: FloatArray, spec: BoardSpec) -> FloatArray:
    """Board pose (board -> world) with its centre at ``centre_world``, its face toward the camera and
    its x axis (the gripper's approach) pointing away from the robot's base."""
    facing = camera_position - centre_world
    facing /= np.linalg.norm(facing)
    z = -facing  # board z points into the board, away from the camera
    outward = np.array([centre_world[0], centre_world[1], 0.0])
    outward = outward / max(np.linalg.norm(outward), 1e-9)
    x = outward - np.dot(outward, z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, z])
    pose[:3, 3] = centre_world - pose[:3, :3] @ board_centre(spec)
    return pose


def in_view(spec: BoardSpec, board_in_world: FloatArray, cam_to_world: FloatArray, intr: CameraIntrinsics,
            margin_px: float = IMAGE_MARGIN_PX) -> bool:
    """Whether the board's whole outline projects at least ``margin_px`` inside the image, 0.2 m or more
    in front of the camera."""
    points = board_outline(spec) @ board_in_world[:3, :3].T + board_in_world[:3, 3]
    in_camera = (points - cam_to_world[:3, 3]) @ cam_to_world[:3, :3]
    if np.any(in_camera[:, 2] < 0.2):
        return False
    u = intr.fx * in_camera[:, 0] / in_camera[:, 2] + intr.cx
    v = intr.fy * in_camera[:, 1] / in_camera[:, 2] + intr.cy
    m = margin_px
    return bool(np.all((u > m) & (u < intr.width - 1 - m) & (v > m) & (v < intr.height - 1 - m)))


def path_clear(robot: RobotModel, start: FloatArray, goal: FloatArray, points_in_gripper: FloatArray,
               min_z: float) -> bool:
    """Whether the gripper's origin and ``points_in_gripper`` (N, 3) stay above ``min_z`` all along the
    straight joint line from ``start`` to ``goal`` (16 samples)."""
    for s in np.linspace(0.0, 1.0, 16):
        gripper = robot.gripper_pose(start + s * (goal - start))
        points = points_in_gripper @ gripper[:3, :3].T + gripper[:3, 3]
        if gripper[2, 3] < min_z or np.min(points[:, 2]) < min_z:
            return False
    return True


def alternating_tilt(rng: np.random.Generator, index: int, tilt_deg: tuple[float, float]) -> FloatArray:
    """A tilt about x then y, each by ``tilt_deg`` (min, max) with signs alternating over the stations'
    ``index`` (+ +, - +, + -, - -) so that every axis turns both ways."""
    sign_x = 1.0 if index % 2 == 0 else -1.0
    sign_y = 1.0 if (index // 2) % 2 == 0 else -1.0
    return (rotation_about(np.array([1.0, 0.0, 0.0]), sign_x * rng.uniform(*tilt_deg))
            @ rotation_about(np.array([0.0, 1.0, 0.0]), sign_y * rng.uniform(*tilt_deg)))


def random_roll(rng: np.random.Generator, roll_deg: float) -> FloatArray:
    """A turn about z by up to ``roll_deg`` either way."""
    return rotation_about(np.array([0.0, 0.0, 1.0]), rng.uniform(-roll_deg, roll_deg))


def board_visible(spec: BoardSpec, board_in_world: FloatArray, cam_to_world: FloatArray, intr: CameraIntrinsics,
                  max_facing_deg: float = MAX_FACING_DEG) -> bool:
    """Whether the board's printed face turns at most ``max_facing_deg`` from the line of sight to its
    centre and its whole outline is in view (:func:`in_view`)."""
    centre = board_in_world[:3, :3] @ board_centre(spec) + board_in_world[:3, 3]
    sight = cam_to_world[:3, 3] - centre
    if np.dot(-board_in_world[:3, 2], sight / np.linalg.norm(sight)) < np.cos(np.radians(max_facing_deg)):
        return False
    return in_view(spec, board_in_world, cam_to_world, intr)


def reach(robot: RobotModel, gripper_in_world: FloatArray, current: FloatArray, points_in_gripper: FloatArray,
          min_z: float) -> FloatArray | None:
    """Joints that put the gripper at ``gripper_in_world`` within the limits, reached from ``current`` on a
    straight joint line that keeps the gripper and ``points_in_gripper`` above ``min_z`` (:func:`path_clear`);
    None when there are none."""
    solution = robot.solve_ik_any(gripper_in_world, [current])
    if not solution.ok or not robot.within_limits(solution.positions):
        return None
    if not path_clear(robot, current, solution.positions, points_in_gripper, min_z):
        return None
    return solution.positions


def plan_stations(robot: RobotModel, nominal_camera: FloatArray, intr: CameraIntrinsics, config: SimCalibrationConfig,
                  start: FloatArray, table_height: float) -> list[FloatArray]:
    """Joint configurations of up to ``config.poses`` stations, in visiting order (see the module).
    nominal_camera: the camera's pose as the operator roughly knows it (OpenCV camera -> world)."""
    rng = np.random.default_rng([config.seed, 9127])
    spec = config.board
    mount = board_mount(spec)
    mount_inverse = invert(mount)
    outline_in_gripper = board_outline(spec) @ mount[:3, :3].T + mount[:3, 3]
    cam = nominal_camera

    def candidate(index: int, current: FloatArray) -> FloatArray | None:
        u = rng.uniform(0.3, 0.7) * intr.width
        v = rng.uniform(0.3, 0.7) * intr.height
        ray = np.array([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0])
        ray /= np.linalg.norm(ray)
        centre = cam[:3, 3] + cam[:3, :3] @ ray * rng.uniform(*config.distance_m)
        board = facing_board_pose(centre, cam[:3, 3], spec)
        turned = np.eye(4)
        turned[:3, :3] = board[:3, :3] @ alternating_tilt(rng, index, config.tilt_deg) @ random_roll(rng, config.roll_deg)
        turned[:3, 3] = centre - turned[:3, :3] @ board_centre(spec)
        if not board_visible(spec, turned, cam, intr):
            return None
        return reach(robot, turned @ mount_inverse, current, outline_in_gripper, table_height + MIN_HEIGHT_M)

    return plan_tour(config.poses, MAX_TRIES_PER_POSE, start, candidate)


def plan_tour(count: int, tries: int, start: FloatArray,
              candidate: Callable[[int, FloatArray], FloatArray | None]) -> list[FloatArray]:
    """Up to ``count`` stations in visiting order: for station ``index``, the first of ``tries`` draws of
    ``candidate(index, current)`` (joints reached from the last station, or None) that is not None;
    a station with none is left out."""
    stations: list[FloatArray] = []
    current = np.asarray(start, dtype=np.float64)
    for index in range(count):
        for _ in range(tries):
            q = candidate(index, current)
            if q is not None:
                stations.append(q)
                current = q
                break
    return stations


# ---------------------------------------------------------------------------------------- the run


def move_to(world: SimWorld, robot: RobotModel, goal: FloatArray, speed_scale: float) -> FloatArray:
    """Move the arm to ``goal`` on a straight joint line timed by TOPP-RA, settle, and return the
    gripper in the base by forward kinematics of the measured joints (what a real controller reports)."""
    start = world.joint_positions()[:7]
    trajectory = time_path(robot.arm.joint_names, np.vstack([start, goal]), robot.max_velocity,
                           robot.max_acceleration, speed_scale=speed_scale)
    outcome = world.follow_trajectory(trajectory)
    if outcome.status != "succeeded":
        raise RuntimeError(f"the move to a station failed: {outcome.status} {outcome.reason}")
    world.step(SETTLE_STEPS)
    return invert(robot.arm.base_pose) @ robot.gripper_pose(world.joint_positions()[:7])


def observe(spec: BoardSpec, frame: RGBDFrame, gripper_in_base: FloatArray,
            truth_board_in_camera: FloatArray) -> tuple[Station, PosePair | None]:
    """Detect the board in a station's frame: the station's record (PnP against the truth) and its pose
    pair (None when the board was not found)."""
    detection = detect_board(spec, frame)
    if detection is None:
        return Station(gripper_in_base, None, None, None), None
    translation, rotation = pose_errors(detection.board_in_camera, truth_board_in_camera)
    pair = PosePair(gripper_in_base, detection.board_in_camera, detection.object_points, detection.image_points)
    return Station(gripper_in_base, detection, translation, rotation), pair


@dataclass(frozen=True)
class Visit:
    """What a tour of the stations gave: each station's record, the pairs where the board was found,
    and the seconds spent moving and capturing, and detecting."""

    stations: tuple[Station, ...]
    pairs: tuple[PosePair, ...]
    move_and_capture_s: float
    detect_s: float


def visit_stations(world: SimWorld, robot: RobotModel, goals: list[FloatArray], spec: BoardSpec, speed_scale: float,
                   rgb_noise_std: float, seed: int,
                   capture: Callable[[int], tuple[RGBDFrame, FloatArray]]) -> Visit:
    """Move to each station (:func:`move_to`), capture (``capture(index)``, from 1: the frame and the
    board's true pose in the camera), add the RGB noise, and detect the board (:func:`observe`)."""
    stations: list[Station] = []
    pairs: list[PosePair] = []
    t_move = t_detect = 0.0
    noise = np.random.default_rng([seed, 5303])
    for index, goal in enumerate(goals, start=1):
        t0 = time.perf_counter()
        gripper_in_base = move_to(world, robot, goal, speed_scale)
        frame, truth_board_in_camera = capture(index)
        if rgb_noise_std > 0.0:
            frame = replace(frame, rgb=noisy_rgb(frame.rgb, rgb_noise_std, noise))
        t_move += time.perf_counter() - t0
        t0 = time.perf_counter()
        station, pair = observe(spec, frame, gripper_in_base, truth_board_in_camera)
        t_detect += time.perf_counter() - t0
        stations.append(station)
        if pair is not None:
            pairs.append(pair)
    return Visit(tuple(stations), tuple(pairs), t_move, t_detect)


def run_sim_calibration(config: SimCalibrationConfig) -> SimCalibrationResult:
    """Build the world, attach the board, visit the stations, detect, solve, compare with the truth."""
    timing: dict[str, float] = {}
    started = time.perf_counter()
    # The cell's camera noises its depth as a real one does (the corners come from the RGB, which it leaves alone).
    camera = config.camera or jittered_camera(config.seed, config.camera_jitter_m,
                                              CameraConfig(depth_noise="sensor", noise_seed=config.seed))
    world = SimWorld(SceneSpec(seed=config.seed, num_objects=0), camera, use_egl=config.use_egl)
    try:
        with tempfile.TemporaryDirectory(prefix="charuco-") as texture_dir:
            board_body = attach_board(world, config.board, Path(texture_dir))
            world.step(SETTLE_STEPS)
            robot = RobotModel(world.describe_arm())
            base_world = robot_base_pose(world)
            # The truth is where the world renders from, never a frame's cam_to_world (a world may report
            # another pose there, see SimWorld.report_camera_pose).
            true_camera = world.true_camera_pose
            first = world.capture()
            nominal = world.run_in_sim(lambda client, _robot: opengl_view_to_cam_to_world(NOMINAL_CAMERA.view_matrix(client)))
            timing["setup_s"] = time.perf_counter() - started
            t0 = time.perf_counter()
            stations_q = plan_stations(robot, nominal, first.intrinsics, config, world.joint_positions()[:7],
                                       world.table_height)
            timing["plan_s"] = time.perf_counter() - t0
            visit = visit_stations(world, robot, stations_q, config.board, config.speed_scale, config.rgb_noise_std,
                                   config.seed, lambda _index: (world.capture(),
                                                                invert(true_camera) @ body_pose_in_sim(world, board_body)))
            timing["move_and_capture_s"] = visit.move_and_capture_s
            timing["detect_s"] = visit.detect_s
            t0 = time.perf_counter()
            result = solve_eye_to_hand(visit.pairs, first.intrinsics, refine=config.refine)
            timing["solve_s"] = time.perf_counter() - t0
            truth_camera = invert(base_world) @ true_camera
            gripper_world = gripper_in_world(world)
            truth_mount = invert(gripper_world) @ body_pose_in_sim(world, board_body)
    finally:
        world.close()
    timing["total_s"] = time.perf_counter() - started
    errors = {m.method: pose_errors(m.camera_in_parent, truth_camera) for m in result.methods}
    translation, rotation = pose_errors(result.camera_in_base, truth_camera)
    return SimCalibrationResult(config, camera, result, truth_camera, truth_mount, base_world,
                                translation_error_mm=translation, rotation_error_deg=rotation, method_errors=errors,
                                stations=visit.stations, timing_s=timing)


def noisy_rgb(rgb: npt.NDArray[np.uint8], std: float, rng: np.random.Generator) -> npt.NDArray[np.uint8]:
    """``rgb`` with Gaussian noise of ``std`` grey levels, rounded and clipped back to uint8."""
    noisy = rgb.astype(np.float64) + rng.normal(0.0, std, rgb.shape)
    return np.clip(np.rint(noisy), 0, 255).astype(np.uint8)


def gripper_in_world(world: SimWorld) -> FloatArray:
    """The gripper frame in the world, as pybullet has it now (the truth, not forward kinematics)."""
    return world.run_in_sim(lambda client, robot: link_frame(client, robot, GRIPPER_LINK))


def pose_errors(estimate: FloatArray, truth: FloatArray) -> tuple[float, float]:
    """(translation error mm, rotation error deg) of a pose against the truth."""
    return float(np.linalg.norm(estimate[:3, 3] - truth[:3, 3]) * 1000.0), rotation_angle_deg(estimate, truth)
