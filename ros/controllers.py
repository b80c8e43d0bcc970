"""ros2_control's arm controllers, served by ``pick-console ros-sim`` over the sim's Panda.

What a real arm's ``ros2_control`` stack exposes, so that a console driving ``ros-sim`` drives any such
arm the same way (names from :class:`ros.arm_config.ArmConfig`):

- ``/<arm_controller>/follow_joint_trajectory`` (control_msgs/action/FollowJointTrajectory), as
  ``joint_trajectory_controller`` serves it. A goal names every arm joint (in any order), its points
  strictly increase in ``time_from_start`` and stay inside the URDF's joint limits; a first point after
  time 0 starts from where the arm is (the controller's own rule), a first point at 0 must be where the
  arm is. An invalid goal is accepted and at once aborted with the standard error code
  (INVALID_JOINTS, INVALID_GOAL, OLD_HEADER_TIMESTAMP) and the reason in ``error_string``, so a client
  learns why; one goal runs at a time and another is rejected while it does. While it runs: feedback
  (desired, actual, error), path tolerances (the goal's, else none), then the goal tolerances (the
  goal's, else :data:`DEFAULT_GOAL_TOLERANCE_RAD`) with PATH_TOLERANCE_VIOLATED /
  GOAL_TOLERANCE_VIOLATED. Cancel halts the arm at the next control step.
- ``/<gripper_controller>/gripper_cmd`` (control_msgs/action/GripperCommand), as
  ``gripper_action_controller`` serves it: ``position`` is the gripper joint's (for the Panda half the
  opening), ``max_effort`` the squeeze (N); the result says where the fingers stopped, whether they
  stalled on something and whether they reached the goal. A stall succeeds (holding an object is a stall).
- A contact reflex, as the Panda's own: a trajectory whose arm meets something (forearm to fingers,
  while the fingers hold nothing; forearm to hand while they do; a contact the goal started in does
  not count, so that the arm can move away from it) stops there, aborted with
  PATH_TOLERANCE_VIOLATED and an ``error_string`` that starts with :data:`CONTACT_PREFIX`. That is how
  a guarded approach ends on any arm that stops on contact.

The sim runs in step with the wall clock while a goal runs (a controller's real time), publishing
``/joint_states`` (positions and velocities) at :data:`MOTION_JOINT_STATE_HZ` of sim time and camera
frames at the publisher's rate. After a goal ends the arm holds for a moment of sim time, so that
what a client sees at rest is an arm at rest.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from builtin_interfaces.msg import Duration
from control_msgs.action import FollowJointTrajectory, GripperCommand
from rclpy.action.server import ActionServer, CancelResponse, GoalResponse, ServerGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectoryPoint

from core.arm import joint_limits_violation
from core.trajectory import JointTrajectory, TrajectoryError
from ros.arm_config import ArmConfig
from ros.sim_publisher import SimPublisher
from sim import SimWorld
from sim.robot import SIM_HZ

FloatArray = npt.NDArray[np.float64]

CONTACT_PREFIX = "contact: "
"""How the contact reflex's abort reason starts (``ros.arm_client`` reads it as a guarded stop)."""
DEFAULT_GOAL_TOLERANCE_RAD = 0.02
START_TOLERANCE_RAD = 0.01
"""A first point at time 0 must be this close to where the arm is."""
MOTION_JOINT_STATE_HZ = 60.0
FEEDBACK_HZ = 20.0
SETTLE_AFTER_GOAL_S = 0.3
"""Sim time the arm holds after a goal ends (a real arm does not freeze mid-deceleration)."""
HALTED_SPEED_RAD_S = 0.02
MAX_RENDER_LEAD_S = 0.05
"""The most the sim runs ahead of the wall clock to make time for a camera frame during motion."""

Codes = FollowJointTrajectory.Result


def duration_s(d: Duration) -> float:
    return float(d.sec) + float(d.nanosec) * 1e-9


def duration_msg(seconds: float) -> Duration:
    total_ns = round(float(seconds) * 1e9)
    return Duration(sec=total_ns // 1_000_000_000, nanosec=total_ns % 1_000_000_000)


class GoalError(ValueError):
    """A FollowJointTrajectory goal the controller will not run: its error code and reason."""

    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = int(code)


def trajectory_from_goal(
    goal: Any, joints: tuple[str, ...], current: FloatArray, lower: FloatArray, upper: FloatArray
) -> JointTrajectory:
    """The goal's trajectory in the arm's joint order, from where the arm is; GoalError when invalid."""
    msg = goal.trajectory
    names = [str(n) for n in msg.joint_names]
    if sorted(names) != sorted(joints) or len(set(names)) != len(names):
        raise GoalError(Codes.INVALID_JOINTS, f"the goal names joints {names}; this controller's are {list(joints)}")
    points = list(msg.points)
    if not points:
        raise GoalError(Codes.INVALID_GOAL, "the trajectory has no points")
    order = [names.index(j) for j in joints]
    n = len(joints)
    times, positions, velocities = [], [], []
    with_velocities = all(len(pt.velocities) == n for pt in points)
    for i, pt in enumerate(points):
        if len(pt.positions) != n:
            raise GoalError(Codes.INVALID_GOAL, f"point {i} has {len(pt.positions)} positions for {n} joints")
        if len(pt.velocities) not in (0, n):
            raise GoalError(Codes.INVALID_GOAL, f"point {i} has {len(pt.velocities)} velocities for {n} joints")
        times.append(duration_s(pt.time_from_start))
        positions.append(np.asarray(pt.positions, dtype=np.float64)[order])
        velocities.append(np.asarray(pt.velocities, dtype=np.float64)[order] if with_velocities else np.zeros(n))
    t = np.asarray(times)
    if np.any(np.diff(t) <= 0.0) or t[0] < 0.0:
        raise GoalError(Codes.INVALID_GOAL, "time_from_start must strictly increase from 0 or later")
    q, qd = np.vstack(positions), np.vstack(velocities)
    if t[0] > 0.0:
        t, q, qd = np.concatenate([[0.0], t]), np.vstack([current, q]), np.vstack([np.zeros(n), qd])
    else:
        offset = float(np.max(np.abs(q[0] - current)))
        if offset > START_TOLERANCE_RAD:
            raise GoalError(
                Codes.INVALID_GOAL,
                f"the first point is at time 0 but {offset:.3f} rad from where the arm is "
                "(start it later, or from the current joints)",
            )
    if not with_velocities and len(t) > 2:
        # positions only: the controller interpolates through them; central differences give a smooth pass
        qd[1:-1] = (q[2:] - q[:-2]) / (t[2:] - t[:-2])[:, None]
    try:
        trajectory = JointTrajectory(tuple(joints), t, q, qd, np.zeros_like(q))
    except TrajectoryError as exc:
        raise GoalError(Codes.INVALID_GOAL, str(exc)) from exc
    outside = joint_limits_violation(trajectory, lower, upper)
    if outside is not None:
        raise GoalError(Codes.INVALID_GOAL, f"outside the joint limits: {outside}")
    return trajectory


def tolerances(entries: Any, joints: tuple[str, ...], default: float) -> FloatArray:
    """Per-joint position tolerances from JointTolerance entries: > 0 that bound, 0 the default,
    < 0 none (infinite), as joint_trajectory_controller reads them."""
    out = np.full(len(joints), float(default))
    for entry in entries:
        name = str(entry.name)
        if name in joints and entry.position != 0.0:
            out[joints.index(name)] = np.inf if entry.position < 0 else float(entry.position)
    return out


def point_msg(q: FloatArray, qd: FloatArray, t: float) -> JointTrajectoryPoint:
    return JointTrajectoryPoint(
        positions=[float(v) for v in q], velocities=[float(v) for v in qd], time_from_start=duration_msg(t)
    )


@dataclass
class ControllerRecord:
    """What the trajectory controller did with one goal (for logs, tests and the stop benchmark)."""

    error_code: int
    status: str
    reason: str
    duration_s: float = 0.0
    cancel_sim_time_s: float | None = None
    halted_sim_time_s: float | None = None
    """Sim time at which a cancelled arm was at rest (all joints below HALTED_SPEED_RAD_S)."""
    extra: dict[str, float] = field(default_factory=dict)


class SimArmControllers:
    """Serves FollowJointTrajectory and GripperCommand on ``node`` over ``world`` (see the module docstring).

    realtime: pace the sim to the wall clock while a goal runs (False: as fast as it computes, for tests).
    reflex: stop a trajectory at the arm's first contact.
    """

    def __init__(
        self,
        node: Node,
        world: SimWorld,
        publisher: SimPublisher,
        config: ArmConfig | None = None,
        *,
        realtime: bool = True,
        reflex: bool = True,
    ) -> None:
        self.node = node
        self.world = world
        self.publisher = publisher
        self.config = config or ArmConfig()
        self.realtime = bool(realtime)
        self.reflex = bool(reflex)
        self.log = node.get_logger()
        self.joints = tuple(world.joint_names()[:7])
        if self.joints != tuple(self.config.joints):
            raise ValueError(f"the sim's arm joints are {list(self.joints)}, the configuration names {list(self.config.joints)}")
        from manipulation.motion import RobotModel

        robot = RobotModel(world.describe_arm())
        self.lower, self.upper = robot.urdf_lower.copy(), robot.urdf_upper.copy()
        self._lock = threading.Lock()
        self._busy = False
        self._stop = threading.Event()
        self._cancel_sim_time: float | None = None
        self.records: list[ControllerRecord] = []
        group = ReentrantCallbackGroup()
        self._trajectory_server = ActionServer(
            node, FollowJointTrajectory, self.config.trajectory_action,
            execute_callback=self._execute_trajectory,
            goal_callback=self._on_goal,  # type: ignore[arg-type]  # rclpy passes the goal request here
            cancel_callback=self._on_cancel,  # type: ignore[arg-type]  # and the goal handle here
            callback_group=group,
        )
        self._gripper_server = ActionServer(
            node, GripperCommand, self.config.gripper_action,
            execute_callback=self._execute_gripper,
            goal_callback=self._on_goal,  # type: ignore[arg-type]
            cancel_callback=self._on_cancel,  # type: ignore[arg-type]
            callback_group=group,
        )

    # ------------------------------------------------------------------ goal / cancel
    def _on_goal(self, goal: Any) -> GoalResponse:
        with self._lock:
            if self._busy:
                self.log.warning("goal rejected: the arm is running another goal")
                return GoalResponse.REJECT
            self._busy = True
            self._stop.clear()
            self._cancel_sim_time = None
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle: ServerGoalHandle) -> CancelResponse:
        self._cancel_sim_time = float(self.world.sim_time_s) if self._cancel_sim_time is None else self._cancel_sim_time
        self._stop.set()
        return CancelResponse.ACCEPT

    def _release(self) -> None:
        with self._lock:
            self._busy = False

    # ------------------------------------------------------------------ the control loop
    def _ticker(self, on_time: Any = None) -> Any:
        """The per-step hook: state publishing, pacing, and ``on_time(t)`` (tolerances, feedback)."""
        every = max(1, round(SIM_HZ / MOTION_JOINT_STATE_HZ))
        steps = [0]
        wall0, sim0 = time.monotonic(), float(self.world.sim_time_s)
        world, publisher = self.world, self.publisher

        def tick(t: float) -> None:
            steps[0] += 1
            if steps[0] % every:
                return
            q = world.joint_positions()
            publisher.publish_joints(list(world.joint_names()), q, velocities=world.joint_velocities())
            if on_time is not None:
                on_time(t, q)
            if not self.realtime:
                publisher.publish_frame_if_due()
                return
            # A render takes its time from the control loop: the sim runs ahead of the wall clock by up
            # to one render (at most MAX_RENDER_LEAD_S) and spends that lead on it, so that a slow
            # renderer lowers the camera's rate during motion, never the controller's.
            cost = publisher.render_seconds
            lead = cost if cost <= MAX_RENDER_LEAD_S else 0.0
            ahead = (float(world.sim_time_s) - sim0) - (time.monotonic() - wall0)
            if cost <= MAX_RENDER_LEAD_S and ahead >= cost and publisher.publish_frame_if_due():
                ahead = (float(world.sim_time_s) - sim0) - (time.monotonic() - wall0)
            if ahead > lead + 0.002:
                time.sleep(ahead - lead)

        return tick

    def _settle(self, record: ControllerRecord | None = None) -> None:
        """Hold for SETTLE_AFTER_GOAL_S of sim time, noting in ``record`` when the arm came to rest."""
        names = list(self.world.joint_names())
        chunk = 2
        for _ in range(int(SETTLE_AFTER_GOAL_S * SIM_HZ) // chunk):
            self.world.step(chunk)
            q, v = self.world.joint_positions(), self.world.joint_velocities()
            self.publisher.publish_joints(names, q, velocities=v)
            if record is not None and record.halted_sim_time_s is None and float(np.max(np.abs(v[:7]))) < HALTED_SPEED_RAD_S:
                record.halted_sim_time_s = float(self.world.sim_time_s)
            if self.realtime:
                time.sleep(chunk / SIM_HZ)

    def _execute_trajectory(self, goal_handle: ServerGoalHandle) -> Any:
        try:
            return self._run_trajectory(goal_handle)
        except Exception as exc:  # a bug must not take the server down; the client gets the reason
            self.log.error(f"follow_joint_trajectory failed: {type(exc).__name__}: {exc}")
            goal_handle.abort()
            return FollowJointTrajectory.Result(error_code=Codes.INVALID_GOAL, error_string=f"internal error: {exc}")
        finally:
            self._release()

    def _run_trajectory(self, goal_handle: ServerGoalHandle) -> Any:
        goal = goal_handle.request
        current = self.world.joint_positions()[:7]
        try:
            stamp = goal.trajectory.header.stamp
            if stamp.sec or stamp.nanosec:
                now = self.node.get_clock().now().nanoseconds * 1e-9
                last = duration_s(goal.trajectory.points[-1].time_from_start) if goal.trajectory.points else 0.0
                if float(stamp.sec) + stamp.nanosec * 1e-9 + last < now:
                    raise GoalError(Codes.OLD_HEADER_TIMESTAMP, "the trajectory's stamp plus its duration is in the past")
            trajectory = trajectory_from_goal(goal, self.joints, current, self.lower, self.upper)
        except GoalError as exc:
            self.log.warning(f"follow_joint_trajectory goal invalid ({exc.code}): {exc}")
            goal_handle.abort()
            self.records.append(ControllerRecord(exc.code, "aborted", str(exc)))
            return FollowJointTrajectory.Result(error_code=exc.code, error_string=str(exc))
        path_tol = tolerances(goal.path_tolerance, self.joints, np.inf)
        goal_tol = tolerances(goal.goal_tolerance, self.joints, DEFAULT_GOAL_TOLERANCE_RAD)
        violation: list[str] = []
        last_feedback = [-1.0]

        def on_time(t: float, q: FloatArray) -> None:
            desired, desired_v = trajectory.sample(t)
            error = q[:7] - desired
            bad = np.flatnonzero(np.abs(error) > path_tol)
            if bad.size and not violation:
                j = int(bad[0])
                violation.append(f"{self.joints[j]} {abs(error[j]):.3f} rad off its path at {t:.2f} s "
                                 f"(tolerance {path_tol[j]:.3f})")
                self._stop.set()
            if t - last_feedback[0] >= 1.0 / FEEDBACK_HZ:
                last_feedback[0] = t
                feedback = FollowJointTrajectory.Feedback(
                    joint_names=list(self.joints),
                    desired=point_msg(desired, desired_v, t),
                    actual=point_msg(q[:7], np.zeros(7), t),
                    error=point_msg(error, np.zeros(7), t),
                )
                feedback.header.stamp = self.node.get_clock().now().to_msg()
                goal_handle.publish_feedback(feedback)  # type: ignore[arg-type]  # rclpy wraps it

        self.publisher.begin_pick()
        record = ControllerRecord(Codes.SUCCESSFUL, "succeeded", "", trajectory.duration_s)
        try:
            result = self.world.follow_trajectory(
                trajectory, guarded=self.reflex, while_holding=True, stop=self._stop, on_tick=self._ticker(on_time)
            )
            if result.status != "succeeded":
                record.cancel_sim_time_s = self._cancel_sim_time
                self._settle(record)
            else:
                self._settle()
        finally:
            self.publisher.end_pick()
        end = self.world.joint_positions()[:7]
        if result.status == "rejected":
            record.error_code, record.status, record.reason = Codes.INVALID_GOAL, "aborted", result.reason
        elif result.status == "contact":
            record.error_code, record.status = Codes.PATH_TOLERANCE_VIOLATED, "aborted"
            record.reason = CONTACT_PREFIX + result.reason
        elif result.status == "stopped" and violation:
            record.error_code, record.status, record.reason = Codes.PATH_TOLERANCE_VIOLATED, "aborted", violation[0]
        elif result.status == "stopped":
            record.status, record.reason = "canceled", "canceled"
            if record.cancel_sim_time_s is not None and record.halted_sim_time_s is not None:
                halted = record.halted_sim_time_s - record.cancel_sim_time_s
                record.reason = f"canceled; the arm was at rest {halted * 1000:.0f} ms of sim time after the cancel"
        else:
            off = np.abs(end - trajectory.end)
            bad = np.flatnonzero(off > goal_tol)
            if bad.size:
                j = int(bad[0])
                record.error_code, record.status = Codes.GOAL_TOLERANCE_VIOLATED, "aborted"
                record.reason = f"{self.joints[j]} ended {off[j]:.3f} rad from its goal (tolerance {goal_tol[j]:.3f})"
        record.duration_s = float(result.time_s)
        self.records.append(record)
        if record.status == "succeeded":
            goal_handle.succeed()
        elif record.status == "canceled":
            goal_handle.canceled()
        else:
            self.log.info(f"follow_joint_trajectory aborted ({record.error_code}): {record.reason}")
            goal_handle.abort()
        return FollowJointTrajectory.Result(error_code=record.error_code, error_string=record.reason)

    def _execute_gripper(self, goal_handle: ServerGoalHandle) -> Any:
        try:
            command = goal_handle.request.command
            ratio = self.config.gripper_position_per_opening
            effort = float(command.max_effort) if command.max_effort > 0 else self.config.gripper_max_effort_n
            self.publisher.begin_pick()
            try:
                out = self.world.command_gripper(float(command.position) / ratio, effort, stop=self._stop,
                                                 on_tick=self._ticker())
            finally:
                self.publisher.end_pick()
            result = GripperCommand.Result(
                position=float(out.position_m) * ratio, effort=effort if out.stalled else 0.0,
                stalled=bool(out.stalled), reached_goal=bool(out.reached_goal),
            )
            if self._stop.is_set():
                goal_handle.canceled()
            elif out.reached_goal or out.stalled:
                goal_handle.succeed()
            else:
                goal_handle.abort()
            return result
        except Exception as exc:
            self.log.error(f"gripper_cmd failed: {type(exc).__name__}: {exc}")
            goal_handle.abort()
            return GripperCommand.Result()
        finally:
            self._release()
