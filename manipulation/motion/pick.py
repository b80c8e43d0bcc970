"""The whole pick as one planned, checked and timed motion.

Segments, in order: a free motion from where the arm is to the pre-grasp pose; the straight line in
to the grasp (guarded: it ends at the first contact the arm senses); the gripper closes; the line up
by the lift height; the carry over the tray (a line, or a free motion when the line is blocked);
the line down to the release; the gripper opens; the line up; a free motion home.

A parallel gripper turned 180 degrees about its approach axis holds the same way, and where an
object lands in the tray does not depend on its yaw, so the grasp and the release are tried in those
variants (least wrist turn first): the first variant whose every segment is reachable and clear wins,
so a joint limit does not sink a good grasp. The carry is a straight line in every variant before any
variant may carry by a free motion (a sampled path swings the held object about). Otherwise the
failure that got furthest is reported.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.arm import ArmDescription
from core.cell import Fixture
from core.geometry import rotation_about_z
from core.grasp import PICK_PHASES, PickPhase, PickPlan
from core.trajectory import DEFAULT_SPEED_SCALE, MotionSegment, PickMotion, SegmentKind
from manipulation.motion.planner import LinePlan, MotionPlanner, MotionPlanningError
from manipulation.motion.robot import RobotModel
from manipulation.motion.scene import CheckMode, CollisionScene
from manipulation.motion.timing import time_path

FloatArray = npt.NDArray[np.float64]



@dataclass(frozen=True)
class MotionConfig:
    """How fast a pick moves. speed_scale scales the joint velocity limits (and, squared, the
    acceleration limits); the line speeds cap the gripper's speed on the straight lines near objects
    (in and up) and over the tray, and the line acceleration its acceleration on every line."""

    speed_scale: float = DEFAULT_SPEED_SCALE
    approach_speed_mps: float = 0.25
    carry_speed_mps: float = 0.5
    line_acceleration_mps2: float = 1.0
    """The gripper's acceleration cap on the straight lines: a light object held by friction slips
    out of a hand that jolts it."""
    place_hover_m: float = 0.05
    approach_step_m: float = 0.01
    line_step_m: float = 0.02

    def __post_init__(self) -> None:
        if not (np.isfinite(self.speed_scale) and 0.0 < self.speed_scale <= 1.0):
            raise ValueError(f"speed scale must be in (0, 1], got {self.speed_scale}")


class PickMotionError(RuntimeError):
    """No motion for the pick: the phase it failed in and why, in operator words."""

    def __init__(self, phase: PickPhase, reason: str) -> None:
        super().__init__(reason)
        self.phase: PickPhase = phase
        self.reason = reason


def _with_rotation(position: npt.ArrayLike, rotation: FloatArray) -> FloatArray:
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = np.asarray(position, dtype=np.float64)
    return pose


def _held_width(plan: PickPlan) -> float:
    """The fingers' opening on the object: its width, squeezed a little."""
    return max(0.0, float(plan.grasp.width) - 0.005)


@dataclass
class _Path:
    phase: PickPhase
    kind: SegmentKind
    waypoints: FloatArray
    cap_mps: float | None
    guarded: bool
    label: str


class ArmReach:
    """The reachability question of a grasp planner, answered from an arm's URDF and a cell's
    fixtures (:meth:`PickMotionPlanner.reachability_check`); safe to call from any thread."""

    def __init__(self, arm: ArmDescription, fixtures: Sequence[Fixture], table_height: float | None = None) -> None:
        self._lock = threading.Lock()
        robot = RobotModel(arm)
        self._planner = PickMotionPlanner(robot, CollisionScene(robot, fixtures, table_height=table_height))

    def __call__(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        with self._lock:
            return self._planner.reachability_check(pose)


class PickMotionPlanner:
    """Plans :class:`core.trajectory.PickMotion` s for one robot in one scene."""

    def __init__(self, robot: RobotModel, scene: CollisionScene, config: MotionConfig | None = None) -> None:
        self.robot = robot
        self.scene = scene
        self.config = config or MotionConfig()
        self.planner = MotionPlanner(robot, scene)

    # ------------------------------------------------------------------ reach
    def reachability_check(self, pose: npt.ArrayLike, pre_grasp_distance: float = 0.10) -> tuple[bool, str]:
        """Can the gripper get to this grasp pose and its pre-grasp pose, the arm (its fingers aside:
        the grasp planner checks them) clear of the fixtures at both? Tries the pose turned 180
        degrees about its approach axis too."""
        pose = np.asarray(pose, dtype=np.float64)
        flip = np.diag([-1.0, -1.0, 1.0])
        seeds = [self.robot.home]
        first: str | None = None
        for rotation in (pose[:3, :3], pose[:3, :3] @ flip):
            target = _with_rotation(pose[:3, 3], rotation)
            pre = _with_rotation(pose[:3, 3] - rotation[:, 2] * pre_grasp_distance, rotation)
            at_pre = self.robot.solve_ik_any(pre, seeds)
            if not at_pre.ok:
                first = first or f"pre-grasp pose {at_pre.reason}"
                continue
            at_grasp = self.robot.solve_ik(target, at_pre.positions)
            if not at_grasp.ok:
                first = first or at_grasp.reason
                continue
            why = None
            for q, where in ((at_grasp.positions, ""), (at_pre.positions, " at the pre-grasp pose")):
                hit = self.scene.first_collision(q, "reach")
                if hit is not None:
                    why = f"{hit.describe()}{where}"
                    break
            if why is None:
                return True, "reachable"
            first = first or why
        return False, first or "unreachable"

    # ------------------------------------------------------------------ the pick
    def plan(self, plan: PickPlan, q_start: npt.ArrayLike) -> PickMotion:
        """The timed motion of ``plan`` from joints ``q_start``; PickMotionError when none is found."""
        started = time.perf_counter()
        q0 = np.asarray(q_start, dtype=np.float64)
        worst: PickMotionError | None = None
        # A carry as a straight line swings the held object least; a free carry only when no variant
        # has that line.
        for free_carry in (False, True):
            for r_grasp, r_place in self._variants(plan):
                try:
                    paths, grasp_pose, place_pose = self._paths(plan, q0, r_grasp, r_place, free_carry=free_carry)
                except PickMotionError as failure:
                    if worst is None or PICK_PHASES.index(failure.phase) > PICK_PHASES.index(worst.phase):
                        worst = failure
                    continue
                planned = time.perf_counter()
                motion = self._timed(paths, plan, grasp_pose, place_pose)
                timed = time.perf_counter()
                motion.timings_ms.update(plan=(planned - started) * 1e3, time=(timed - planned) * 1e3)
                return motion
            if worst is not None and worst.phase != "carry":
                break
        assert worst is not None
        raise worst

    def _variants(self, plan: PickPlan) -> list[tuple[FloatArray, FloatArray]]:
        rot = plan.grasp.pose[:3, :3]
        flip = rotation_about_z(np.pi)
        variants = []
        for r_grasp in (rot, rot @ flip):
            for extra in (0.0, np.pi / 2, -np.pi / 2):
                r_yaw = rotation_about_z(plan.place_yaw + extra)
                for r_place in (r_yaw @ r_grasp, r_yaw @ r_grasp @ flip):
                    turn = float(np.arccos(np.clip((np.trace(r_grasp.T @ r_place) - 1) / 2, -1, 1)))
                    variants.append((turn + (0.0 if extra == 0.0 else 1e-3), len(variants), r_grasp, r_place))
        variants.sort(key=lambda v: (v[0], v[1]))
        return [(g, p) for _, _, g, p in variants]

    def _line(self, phase: PickPhase, q: FloatArray, pose: FloatArray, mode: CheckMode, what: str,
              width: float | None, step: float) -> LinePlan:
        try:
            return self.planner.line(q, pose, mode=mode, what=what, gripper_width_m=width, step_m=step)
        except MotionPlanningError as error:
            raise PickMotionError(phase, str(error)) from None

    def _free(self, phase: PickPhase, a: FloatArray, b: FloatArray, what: str, mode: CheckMode, width: float | None) -> FloatArray:
        try:
            return self.planner.free(a, b, what=what, mode=mode, gripper_width_m=width)
        except MotionPlanningError as error:
            raise PickMotionError(phase, str(error)) from None

    def _paths(self, plan: PickPlan, q0: FloatArray, r_grasp: FloatArray, r_place: FloatArray, *, free_carry: bool
               ) -> tuple[list[_Path], FloatArray, FloatArray]:
        cfg = self.config
        robot = self.robot
        open_w = plan.open_width
        held_w = _held_width(plan)
        grasp_pose = _with_rotation(plan.grasp.pose[:3, 3], r_grasp)
        pre_pose = _with_rotation(grasp_pose[:3, 3] - r_grasp[:, 2] * plan.pre_grasp_distance, r_grasp)
        lift_pose = _with_rotation(grasp_pose[:3, 3] + np.array([0.0, 0.0, plan.lift_height]), r_grasp)
        place_xyz = np.asarray(plan.place_position, dtype=np.float64)
        hover_pose = _with_rotation(place_xyz + np.array([0.0, 0.0, cfg.place_hover_m]), r_place)
        over_z = max(lift_pose[2, 3], hover_pose[2, 3])
        over_pose = _with_rotation([place_xyz[0], place_xyz[1], over_z], r_place)
        place_pose = _with_rotation(place_xyz, r_place)
        retreat_pose = _with_rotation(place_xyz + np.array([0.0, 0.0, plan.post_place_retreat]), r_place)

        at_pre = robot.solve_ik_any(pre_pose, [q0, robot.home])
        if not at_pre.ok:
            raise PickMotionError("approach", f"the pre-grasp pose is {at_pre.reason}")
        to_pre = self._free("approach", q0, at_pre.positions, "the move to the pre-grasp pose", "free", open_w)
        approach = self._line("approach", at_pre.positions, grasp_pose, "near", "the approach", open_w, cfg.approach_step_m)
        q_grasp = approach.waypoints[-1]
        lift = self._line("lift", q_grasp, lift_pose, "held", "the lift", held_w, cfg.line_step_m)
        q_lift = lift.waypoints[-1]
        try:
            carry = self.planner.line(q_lift, over_pose, mode="held", what="the carry", gripper_width_m=held_w, step_m=cfg.line_step_m)
            rows = [carry.waypoints]
            if over_z > hover_pose[2, 3] + 1e-6:
                down = self.planner.line(carry.waypoints[-1], hover_pose, mode="held", what="the carry",
                                         gripper_width_m=held_w, step_m=cfg.line_step_m)
                rows.append(down.waypoints[1:])
            carry_waypoints = np.vstack(rows)
            carry_kind: SegmentKind = "line"
        except MotionPlanningError as error:
            at_hover = robot.solve_ik_any(hover_pose, [q_lift, robot.home])
            if not at_hover.ok:
                raise PickMotionError("carry", f"the pose over the tray is {at_hover.reason}") from None
            if not free_carry:
                raise PickMotionError("carry", str(error)) from None
            carry_waypoints = self._free("carry", q_lift, at_hover.positions, "the carry", "held", held_w)
            carry_kind = "free"
        q_hover = carry_waypoints[-1]
        place = self._line("place", q_hover, place_pose, "held", "the move down to the release", held_w, cfg.line_step_m)
        q_place = place.waypoints[-1]
        retreat = self._line("retreat", q_place, retreat_pose, "free", "the retreat", open_w, cfg.line_step_m)
        q_retreat = retreat.waypoints[-1]
        home = self._free("retreat", q_retreat, robot.home, "the move home", "free", open_w)
        paths = [
            _Path("approach", "free", to_pre, None, False, "to the pre-grasp pose"),
            _Path("approach", "line", approach.waypoints, cfg.approach_speed_mps, True, "in to the grasp"),
            _Path("lift", "line", lift.waypoints, cfg.approach_speed_mps, False, "up with the object"),
            _Path("carry", carry_kind, carry_waypoints, cfg.carry_speed_mps, False, "over to the tray"),
            _Path("place", "line", place.waypoints, cfg.approach_speed_mps, False, "down to the release"),
            _Path("retreat", "line", retreat.waypoints, cfg.approach_speed_mps, False, "up from the tray"),
            _Path("retreat", "free", home, None, False, "home"),
        ]
        return paths, grasp_pose, place_pose

    def _timed(self, paths: list[_Path], plan: PickPlan, grasp_pose: FloatArray, place_pose: FloatArray) -> PickMotion:
        robot = self.robot
        names = robot.arm.joint_names

        def position(q: FloatArray) -> FloatArray:
            return robot.gripper_pose(q)[:3, 3]

        segments = []
        for path in paths:
            trajectory = time_path(
                names, path.waypoints, robot.max_velocity, robot.max_acceleration,
                speed_scale=self.config.speed_scale, max_cartesian_speed=path.cap_mps,
                gripper_position=position if path.cap_mps is not None else None,
                position_limits=(robot.urdf_lower, robot.urdf_upper),
                max_cartesian_acceleration=self.config.line_acceleration_mps2 if path.cap_mps is not None else None,
            )
            segments.append(MotionSegment(path.phase, path.kind, trajectory, guarded=path.guarded, label=path.label))
        return PickMotion(
            segments=tuple(segments), close_after=1, open_after=4, grasp_pose=grasp_pose, place_pose=place_pose,
            speed_scale=self.config.speed_scale, held_width_m=_held_width(plan),
        )

    def lift_from(self, q_now: npt.ArrayLike, height_m: float, gripper_width_m: float) -> MotionSegment | None:
        """A timed straight line up by ``height_m`` from joints ``q_now`` (after a guarded approach
        stopped short of the grasp); None when the arm cannot follow that line."""
        q = np.asarray(q_now, dtype=np.float64)
        top = self.robot.gripper_pose(q)
        top[2, 3] += height_m
        try:
            line = self.planner.line(q, top, mode="held", what="the lift", gripper_width_m=gripper_width_m,
                                     step_m=self.config.line_step_m)
        except MotionPlanningError:
            return None
        robot = self.robot
        trajectory = time_path(
            robot.arm.joint_names, line.waypoints, robot.max_velocity, robot.max_acceleration,
            speed_scale=self.config.speed_scale, max_cartesian_speed=self.config.approach_speed_mps,
            gripper_position=lambda qq: robot.gripper_pose(qq)[:3, 3],
            position_limits=(robot.urdf_lower, robot.urdf_upper),
            max_cartesian_acceleration=self.config.line_acceleration_mps2,
        )
        return MotionSegment("lift", "line", trajectory, label="up with the object")
