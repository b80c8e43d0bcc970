"""Free motions and straight lines, each checked against the planning scene.

A free motion first tries the straight joint-space line (most free motions in an open cell are
clear, and it is the shortest); when that collides, OMPL's RRTConnect searches for a path and the
path is shortened. A straight line of the gripper is solved pose by pose with IK seeded by the pose
before, so it stays on one branch; a jump between neighbouring poses means the arm would swing
through a singularity or a limit, and the line is refused.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
import numpy.typing as npt
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from core.geometry import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from manipulation.motion.robot import RobotModel
from manipulation.motion.scene import CheckMode, Collision, CollisionScene

FloatArray = npt.NDArray[np.float64]

CHECK_STEP_RAD = 0.02
"""Collision checks along a joint-space motion are at most this far apart (any joint)."""
LINE_STEP_M = 0.01
LINE_STEP_RAD = np.deg2rad(5.0)
MAX_LINE_JUMP_RAD = 0.25
"""Neighbouring poses of a straight line whose IK answers differ more than this (any joint) are a
swing, not a line."""
PLAN_TIME_S = 0.5
SIMPLIFY_TIME_S = 0.05


# OMPL's sampler is one per process and takes its seed before its first use only: seeded here, a
# process that plans the same queries in the same order plans the same paths. Its informational
# messages (one per query) are not for the operator.
ou.RNG.setSeed(1)
ou.setLogLevel(ou.LOG_WARN)


class MotionPlanningError(RuntimeError):
    """No motion was found; the message says why in operator words."""


@dataclass(frozen=True)
class LinePlan:
    """Joint waypoints of a straight gripper line, and its length (m)."""

    waypoints: FloatArray
    length_m: float


def _slerp(q0: FloatArray, q1: FloatArray, t: float) -> FloatArray:
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = float(np.arccos(dot))
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


def line_poses(start: npt.ArrayLike, end: npt.ArrayLike, step_m: float = LINE_STEP_M) -> list[FloatArray]:
    """Poses from ``start`` to ``end`` (4x4), positions on the straight line and rotations slerped,
    at most ``step_m`` and LINE_STEP_RAD apart; ``start`` itself excluded."""
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    qa, qb = matrix_to_quat_xyzw(a[:3, :3]), matrix_to_quat_xyzw(b[:3, :3])
    angle = 2.0 * float(np.arccos(np.clip(abs(float(np.dot(qa, qb))), 0.0, 1.0)))
    distance = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
    n = max(1, int(np.ceil(distance / step_m)), int(np.ceil(angle / LINE_STEP_RAD)))
    poses = []
    for i in range(1, n + 1):
        t = i / n
        pose = np.eye(4)
        pose[:3, :3] = quat_xyzw_to_matrix(_slerp(qa, qb, t))
        pose[:3, 3] = a[:3, 3] + (b[:3, 3] - a[:3, 3]) * t
        poses.append(pose)
    return poses


def densify(waypoints: FloatArray, step_rad: float = CHECK_STEP_RAD) -> FloatArray:
    """The joint path with samples added so no joint moves more than ``step_rad`` between two."""
    rows = [waypoints[0]]
    for a, b in pairwise(waypoints):
        n = max(1, int(np.ceil(float(np.max(np.abs(b - a))) / step_rad)))
        rows.extend(a + (b - a) * (i / n) for i in range(1, n + 1))
    return np.vstack(rows)


class MotionPlanner:
    """Plans free motions and straight lines for one robot in one scene."""

    def __init__(self, robot: RobotModel, scene: CollisionScene) -> None:
        self.robot = robot
        self.scene = scene

    def path_collision(
        self, waypoints: FloatArray, mode: CheckMode = "free", gripper_width_m: float | None = None
    ) -> tuple[int, Collision] | None:
        """The first densified sample of a joint path in collision (its index, the pair); None if clear."""
        dense = densify(np.asarray(waypoints, dtype=np.float64))
        for i, q in enumerate(dense):
            hit = self.scene.first_collision(q, mode, gripper_width_m)
            if hit is not None:
                return i, hit
        return None

    def line(self, q_start: npt.ArrayLike, pose_end: npt.ArrayLike, *, mode: CheckMode, what: str,
             gripper_width_m: float | None = None, step_m: float = LINE_STEP_M) -> LinePlan:
        """Joint waypoints that move the gripper in a straight line from where it is at ``q_start`` to
        ``pose_end``, each pose reached, in limits, and clear in ``mode``."""
        q = np.asarray(q_start, dtype=np.float64)
        start = self.robot.gripper_pose(q)
        rows = [q]
        for pose in line_poses(start, pose_end, step_m):
            sol = self.robot.solve_ik(pose, rows[-1])
            if not sol.ok:
                raise MotionPlanningError(f"{what}: the gripper cannot follow the line there ({sol.reason})")
            if float(np.max(np.abs(sol.positions - rows[-1]))) > MAX_LINE_JUMP_RAD:
                raise MotionPlanningError(f"{what}: the arm would swing its joints to stay on the line")
            rows.append(sol.positions)
        waypoints = np.vstack(rows)
        hit = self.path_collision(waypoints, mode, gripper_width_m)
        if hit is not None:
            raise MotionPlanningError(f"{what}: {hit[1].describe()}")
        length = float(np.linalg.norm(np.asarray(pose_end)[:3, 3] - start[:3, 3]))
        return LinePlan(waypoints, length)

    def free(self, q_start: npt.ArrayLike, q_goal: npt.ArrayLike, *, what: str, mode: CheckMode = "free",
             gripper_width_m: float | None = None) -> FloatArray:
        """Joint waypoints of a clear motion from ``q_start`` to ``q_goal``."""
        a = np.asarray(q_start, dtype=np.float64)
        b = np.asarray(q_goal, dtype=np.float64)
        for q, where in ((a, "start"), (b, "goal")):
            hit = self.scene.first_collision(q, mode, gripper_width_m)
            if hit is not None:
                raise MotionPlanningError(f"{what}: at its {where}, {hit.describe()}")
        direct = np.vstack([a, b])
        if self.path_collision(direct, mode, gripper_width_m) is None:
            return direct
        return self._search(a, b, what=what, mode=mode, gripper_width_m=gripper_width_m)

    def _search(self, a: FloatArray, b: FloatArray, *, what: str, mode: CheckMode, gripper_width_m: float | None) -> FloatArray:
        n = len(a)
        space = ob.RealVectorStateSpace(n)
        bounds = ob.RealVectorBounds(n)
        for i in range(n):
            bounds.setLow(i, float(self.robot.lower[i]))
            bounds.setHigh(i, float(self.robot.upper[i]))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        scene = self.scene

        def valid(state: object) -> bool:
            q = np.fromiter((state[i] for i in range(n)), dtype=np.float64, count=n)  # pyright: ignore[reportIndexIssue]
            return scene.is_clear(q, mode, gripper_width_m)

        checker: Callable[[object], bool] = valid
        setup.setStateValidityChecker(checker)
        info = setup.getSpaceInformation()
        extent = float(np.linalg.norm(self.robot.upper - self.robot.lower))
        info.setStateValidityCheckingResolution(CHECK_STEP_RAD / extent)
        start: Any = space.allocState()  # OMPL's Python states are indexable; its stubs do not say so
        goal: Any = space.allocState()
        for i in range(n):
            start[i], goal[i] = float(a[i]), float(b[i])
        setup.setStartAndGoalStates(start, goal)
        setup.setPlanner(og.RRTConnect(info))
        status = setup.solve(PLAN_TIME_S)
        if not setup.haveExactSolutionPath():
            raise MotionPlanningError(f"{what}: no collision-free path found ({status.asString()})")
        setup.simplifySolution(SIMPLIFY_TIME_S)
        path = setup.getSolutionPath()
        states: list[Any] = [path.getState(k) for k in range(path.getStateCount())]
        rows = [[state[i] for i in range(n)] for state in states]
        waypoints = np.asarray(rows, dtype=np.float64)
        waypoints[0], waypoints[-1] = a, b
        hit = self.path_collision(waypoints, mode, gripper_width_m)
        if hit is not None:
            raise MotionPlanningError(f"{what}: the path found still touches ({hit[1].describe()})")
        return waypoints
