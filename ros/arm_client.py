"""An arm driven through its ROS 2 controllers: the :class:`core.arm.Arm` face over the network.

:class:`RosArm` sends each joint trajectory as a FollowJointTrajectory goal and each gripper command
as a GripperCommand goal (names from :class:`ros.arm_config.ArmConfig`), reads ``/joint_states`` and
the arm's base pose from ``/tf_static``. It is what ``--arm ros`` plugs into the pipeline, and it is the
same for ``pick-console ros-sim`` and for a real arm's ros2_control stack.

Rules, each because the arm is another process that may vanish at any moment:

- every wait is bounded: a trajectory's result by its own duration plus the configuration's margin
  (then the goal is cancelled and reported), a server's answer by ``server_timeout_s``; nothing blocks
  a caller for longer;
- ``stop_motion`` (the console's Stop and deadman) cancels every goal this arm has running, and a
  goal sent while a stop is set is cancelled as soon as it is accepted;
- a guarded segment and any other are sent the same way: an arm that stops on contact (the Panda's
  reflex, ``ros-sim``'s) aborts the goal with an ``error_string`` that starts with
  :data:`ros.controllers.CONTACT_PREFIX`, which this client reports as status ``contact``;
- after every goal the joints are read from states published after it ended: a reader behind a fast
  stream would otherwise plan the next motion from where the arm was;
- the fingers' opening is the sum of ``opening_joints`` when the joint states carry them (the sim's
  fingers move independently), else the gripper joint over its ratio;
- joint states older than ``max_state_age_s`` mean the arm is gone: :meth:`RosArm.available` says so,
  and a trajectory is not sent.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from control_msgs.action import FollowJointTrajectory, GripperCommand
from rclpy.action.client import ActionClient, ClientGoalHandle
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from tf2_msgs.msg import TFMessage
from trajectory_msgs.msg import JointTrajectoryPoint

from core.arm import ArmDescription, GripperResult, TrajectoryResult
from core.cell import CellUnavailable
from core.trajectory import JointTrajectory
from ros import conversions as cv
from ros.arm_config import ArmConfig
from ros.controllers import CONTACT_PREFIX, duration_msg
from ros.names import TF_STATIC_TOPIC, TF_TOPIC
from ros.sync import LATCHED_QOS

FloatArray = npt.NDArray[np.float64]

STATUS_SUCCEEDED, STATUS_CANCELED, STATUS_ABORTED = 4, 5, 6
FRESH_STATE_TIMEOUT_S = 1.0
Codes = FollowJointTrajectory.Result


class ArmUnavailable(CellUnavailable):
    """The arm's controllers or joint states are not there (the message says what is missing)."""


class RosArm:
    """:class:`core.arm.Arm` over FollowJointTrajectory, GripperCommand and ``/joint_states`` on ``node``
    (whose executor the caller spins, after this is built: rclpy adds an action client to its node before
    the client is ready to be waited on, and an executor already spinning that node dies on it).
    ``describe`` gives what the URDF does not (see :class:`core.arm.ArmDescription`); the base pose comes
    from ``/tf_static`` when it is published."""

    def __init__(
        self, node: Node, config: ArmConfig, describe: ArmDescription, *, max_state_age_s: float = 2.0
    ) -> None:
        self.node = node
        self.config = config
        self._description = describe
        self.max_state_age_s = float(max_state_age_s)
        self._lock = threading.Lock()
        self._state: tuple[float, list[str], FloatArray, FloatArray] | None = None
        self._base_pose: FloatArray | None = None
        self._active: dict[int, ClientGoalHandle] = {}
        self._stop = threading.Event()
        self.states_received = 0
        group = ReentrantCallbackGroup()
        self._trajectory = ActionClient(node, FollowJointTrajectory, config.trajectory_action, callback_group=group)
        self._gripper = ActionClient(node, GripperCommand, config.gripper_action, callback_group=group)
        # Depth 1: a reader that fell behind a fast stream skips to the newest state instead of working
        # through a backlog (what :meth:`_await_fresh_state` relies on).
        node.create_subscription(JointState, config.joint_states_topic, self._on_joint_state, QoSProfile(depth=1),
                                 callback_group=group)
        node.create_subscription(TFMessage, TF_STATIC_TOPIC, self._on_tf, LATCHED_QOS, callback_group=group)
        node.create_subscription(TFMessage, TF_TOPIC, self._on_tf, 10, callback_group=group)

    # ------------------------------------------------------------------ subscriptions
    def _on_joint_state(self, msg: JointState) -> None:
        names = [str(n) for n in msg.name]
        if not all(j in names for j in self.config.joints):
            return  # another publisher's subset (e.g. a second gripper)
        position = np.asarray(msg.position, dtype=np.float64)
        velocity = np.asarray(msg.velocity, dtype=np.float64) if len(msg.velocity) == len(names) else np.zeros(len(names))
        with self._lock:
            self._state = (time.monotonic(), names, position, velocity)
            self.states_received += 1

    def _on_tf(self, msg: TFMessage) -> None:
        for t in msg.transforms:
            if str(t.header.frame_id) == self.config.world_frame and str(t.child_frame_id) == self.config.base_frame:
                with self._lock:
                    self._base_pose = cv.matrix_from_transform(t.transform)

    # ------------------------------------------------------------------ state
    def available(self) -> tuple[bool, str]:
        """Whether the arm answers now: fresh joint states and both action servers; the reason when not."""
        with self._lock:
            state = self._state
        if state is None:
            return False, f"no joint states on /{self.config.joint_states_topic} yet"
        age = time.monotonic() - state[0]
        if age > self.max_state_age_s:
            return False, f"the last joint state on /{self.config.joint_states_topic} is {age:.1f} s old"
        if not self._trajectory.server_is_ready():
            return False, f"no action server on /{self.config.trajectory_action}"
        if not self._gripper.server_is_ready():
            return False, f"no action server on /{self.config.gripper_action}"
        return True, ""

    def wait_until_available(self, timeout_s: float) -> None:
        """Block until :meth:`available` (at most ``timeout_s``); ArmUnavailable with the reason otherwise."""
        deadline = time.monotonic() + timeout_s
        ok, why = self.available()
        while not ok and time.monotonic() < deadline:
            time.sleep(0.05)
            ok, why = self.available()
        if not ok:
            raise ArmUnavailable(f"the arm is not available: {why}")

    def _latest(self) -> tuple[list[str], FloatArray, FloatArray]:
        with self._lock:
            state = self._state
        if state is None:
            raise ArmUnavailable(f"no joint states on /{self.config.joint_states_topic}: is the arm's driver running?")
        return state[1], state[2], state[3]

    def describe_arm(self) -> ArmDescription:
        with self._lock:
            base = self._base_pose
        if base is None:
            return self._description
        from dataclasses import replace

        return replace(self._description, base_pose=base.copy())

    def joint_names(self) -> list[str]:
        names, _, _ = self._latest()
        planning = list(self.config.joints)
        return planning + [n for n in names if n not in planning]

    def joint_positions(self) -> FloatArray:
        names, position, _ = self._latest()
        return np.array([position[names.index(n)] for n in self.joint_names()])

    def joint_velocities(self) -> FloatArray:
        names, _, velocity = self._latest()
        return np.array([velocity[names.index(n)] for n in self.joint_names()])

    def arm_positions(self) -> FloatArray:
        return self.joint_positions()[: len(self.config.joints)]

    def gripper_opening(self) -> float:
        """The fingers' opening (m) from the joint states (see ``ArmConfig.opening_joints``)."""
        names, position, _ = self._latest()
        fingers = self.config.opening_joints
        if fingers and all(j in names for j in fingers):
            return float(sum(position[names.index(j)] for j in fingers))
        if self.config.gripper_joint not in names:
            return float("nan")
        return float(position[names.index(self.config.gripper_joint)]) / self.config.gripper_position_per_opening

    def robot_description(self) -> Path:
        return self._description.urdf

    # ------------------------------------------------------------------ goals
    def _send(self, client: ActionClient, goal: Any, action: str) -> ClientGoalHandle:
        if not client.wait_for_server(timeout_sec=self.config.server_timeout_s):
            raise ArmUnavailable(f"no action server on /{action} within {self.config.server_timeout_s:.0f} s")
        future = client.send_goal_async(goal)
        if not _wait(future, self.config.server_timeout_s):
            raise ArmUnavailable(f"/{action} did not answer the goal within {self.config.server_timeout_s:.0f} s")
        handle = future.result()
        if handle is None or not handle.accepted:
            raise ArmUnavailable(f"/{action} rejected the goal (is another client moving the arm?)")
        with self._lock:
            self._active[id(handle)] = handle
        return handle

    def _await_fresh_state(self, timeout_s: float = FRESH_STATE_TIMEOUT_S) -> None:
        """Wait for two joint states to arrive after now: the second was published after whatever
        ended the goal, so the joints read next are where the arm is, not where it was. Bounded: a
        driver that went quiet is :meth:`available`'s to report."""
        with self._lock:
            target = self.states_received + 2
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self.states_received >= target:
                    return
            time.sleep(0.002)

    def _finish(self, handle: ClientGoalHandle, timeout_s: float, stop: threading.Event | None) -> tuple[Any, str]:
        """Wait for the goal's result (cancelling it on ``stop``, on :meth:`stop_motion` or after
        ``timeout_s``): (the result response or None, why it was cancelled or '')."""
        result = handle.get_result_async()
        deadline = time.monotonic() + timeout_s
        why = ""
        try:
            while not result.done():
                if not why and ((stop is not None and stop.is_set()) or self._stop.is_set()):
                    why = "stopped"
                    handle.cancel_goal_async()
                elif not why and time.monotonic() > deadline:
                    why = f"no result within {timeout_s:.1f} s: cancelled"
                    handle.cancel_goal_async()
                    deadline = time.monotonic() + self.config.server_timeout_s
                elif why and time.monotonic() > deadline:
                    return None, why + " (and the cancel was not answered: the arm may be gone)"
                time.sleep(0.005)
            self._await_fresh_state()
            return result.result(), why
        finally:
            with self._lock:
                self._active.pop(id(handle), None)

    def follow_trajectory(
        self, trajectory: JointTrajectory, *, guarded: bool = False, stop: threading.Event | None = None
    ) -> TrajectoryResult:
        """One FollowJointTrajectory goal (see the module docstring for ``guarded``)."""
        del guarded  # the arm's own contact stop ends any goal; see the module docstring
        ok, why = self.available()
        if not ok:
            return TrajectoryResult("aborted", self._positions_or_nan(), f"the arm is not available: {why}")
        if tuple(trajectory.joint_names) != tuple(self.config.joints):
            return TrajectoryResult("rejected", self.arm_positions(),
                                    f"the trajectory names {list(trajectory.joint_names)}, the arm {list(self.config.joints)}")
        goal = FollowJointTrajectory.Goal()
        goal.trajectory.joint_names = list(trajectory.joint_names)
        goal.trajectory.points = [
            JointTrajectoryPoint(
                positions=[float(v) for v in trajectory.positions[i]],
                velocities=[float(v) for v in trajectory.velocities[i]],
                accelerations=[float(v) for v in trajectory.accelerations[i]],
                time_from_start=duration_msg(float(trajectory.times_s[i])),
            )
            for i in range(len(trajectory.times_s))
        ]
        started = time.monotonic()
        try:
            handle = self._send(self._trajectory, goal, self.config.trajectory_action)
        except ArmUnavailable as exc:
            return TrajectoryResult("aborted", self._positions_or_nan(), str(exc))
        response, why = self._finish(handle, trajectory.duration_s + self.config.goal_timeout_margin_s, stop)
        elapsed = time.monotonic() - started
        positions = self._positions_or_nan()
        if response is None:
            return TrajectoryResult("aborted", positions, why, elapsed)
        code, text = int(response.result.error_code), str(response.result.error_string)
        status = int(response.status)
        if status == STATUS_SUCCEEDED and code == Codes.SUCCESSFUL:
            return TrajectoryResult("succeeded", positions, "", elapsed)
        if status == STATUS_CANCELED:
            said = f"{why or 'cancelled'} ({text})" if text else (why or "cancelled")
            return TrajectoryResult("stopped" if why == "stopped" else "aborted", positions, said, elapsed)
        if code == Codes.PATH_TOLERANCE_VIOLATED and text.startswith(CONTACT_PREFIX):
            return TrajectoryResult("contact", positions, text[len(CONTACT_PREFIX):], elapsed)
        if code in (Codes.INVALID_GOAL, Codes.INVALID_JOINTS, Codes.OLD_HEADER_TIMESTAMP):
            return TrajectoryResult("rejected", positions, f"the controller refused the goal ({code}): {text}", elapsed)
        return TrajectoryResult("aborted", positions, f"the controller aborted the goal ({code}): {text}", elapsed)

    def command_gripper(self, width_m: float, max_effort_n: float, *, stop: threading.Event | None = None) -> GripperResult:
        """One GripperCommand goal; a gripper that does not answer reads as not having reached its goal."""
        ratio = self.config.gripper_position_per_opening
        goal = GripperCommand.Goal()
        goal.command.position = float(width_m) * ratio
        goal.command.max_effort = float(max_effort_n)
        try:
            handle = self._send(self._gripper, goal, self.config.gripper_action)
        except ArmUnavailable:
            return GripperResult(self.gripper_opening_or_nan(), False, False)
        response, _ = self._finish(handle, self.config.server_timeout_s + 5.0, stop)
        if response is None:
            return GripperResult(self.gripper_opening_or_nan(), False, False)
        r = response.result
        return GripperResult(float(r.position) / ratio, bool(r.stalled), bool(r.reached_goal))

    def stop_motion(self) -> None:
        """Cancel every goal this arm has running (Stop, deadman); returns once the cancels are sent."""
        with self._lock:
            handles = list(self._active.values())
        for handle in handles:
            handle.cancel_goal_async()

    def _positions_or_nan(self) -> FloatArray:
        try:
            return self.arm_positions()
        except ArmUnavailable:
            return np.full(len(self.config.joints), np.nan)

    def gripper_opening_or_nan(self) -> float:
        try:
            return self.gripper_opening()
        except ArmUnavailable:
            return float("nan")


def _wait(future: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not future.done():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True
