"""Done-when for the arm's controllers: ``ros-sim`` serves FollowJointTrajectory and GripperCommand as
ros2_control does, and a plain rclpy client moves its arm through them. ``ros-sim`` is its own process
on a loopback graph; the clients here use nothing of this project's but the message types."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ros.testing import RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow

ARM = "panda_arm_controller/follow_joint_trajectory"
GRIPPER = "panda_hand_controller/gripper_cmd"
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosProcess]:
    log = tmp_path_factory.mktemp("ros_controllers") / "sim.log"
    process = RosProcess(["ros-sim", "--no-pick", "--seed", "3", "--objects", "1"], log)
    try:
        process.wait_for("ros-sim ready", 180)
        yield process
    finally:
        process.stop()


def _spin_until_shutdown(executor: Any, context: Any) -> None:
    """An executor's loop for a spin thread, until its context shuts down."""
    from rclpy.executors import ExternalShutdownException

    try:
        while context.ok():
            executor.spin_once(timeout_sec=0.05)
    except ExternalShutdownException:
        pass


class Client:
    """A plain rclpy node: the two action clients and a /joint_states listener, spun on a thread."""

    def __init__(self) -> None:
        import rclpy
        from control_msgs.action import FollowJointTrajectory, GripperCommand
        from rclpy.action.client import ActionClient
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState

        ros_env()
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("plain_controller_client", context=self.context)
        self.arm = ActionClient(self.node, FollowJointTrajectory, ARM)
        self.gripper = ActionClient(self.node, GripperCommand, GRIPPER)
        self.states: list[tuple[float, dict[str, float], dict[str, float]]] = []
        self._lock = threading.Lock()
        self.node.create_subscription(JointState, "joint_states", self._on_state, 50)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=_spin_until_shutdown, args=(self.executor, self.context), daemon=True)
        self.thread.start()
        assert self.arm.wait_for_server(timeout_sec=30.0), "no FollowJointTrajectory server"
        assert self.gripper.wait_for_server(timeout_sec=30.0), "no GripperCommand server"
        deadline = time.monotonic() + 15.0
        while not self.states and time.monotonic() < deadline:
            time.sleep(0.05)
        assert self.states, "no /joint_states"

    def _on_state(self, msg: Any) -> None:
        names = list(msg.name)
        with self._lock:
            self.states.append((time.monotonic(), dict(zip(names, msg.position, strict=True)),
                                dict(zip(names, msg.velocity, strict=False))))

    def joints(self) -> np.ndarray:
        with self._lock:
            last = self.states[-1][1]
        return np.array([last[j] for j in JOINTS])

    def finger(self) -> float:
        with self._lock:
            return float(self.states[-1][1]["panda_finger_joint1"])

    def trajectory_goal(self, points: list[tuple[float, np.ndarray]], names: list[str] = JOINTS) -> Any:
        from builtin_interfaces.msg import Duration
        from control_msgs.action import FollowJointTrajectory
        from trajectory_msgs.msg import JointTrajectoryPoint

        goal = FollowJointTrajectory.Goal()
        goal.trajectory.joint_names = list(names)
        goal.trajectory.points = [
            JointTrajectoryPoint(positions=[float(v) for v in q],
                                 time_from_start=Duration(sec=int(t), nanosec=int((t - int(t)) * 1e9)))
            for t, q in points
        ]
        return goal

    def send(self, client: Any, goal: Any, *, cancel_after_s: float | None = None, timeout_s: float = 60.0) -> tuple[int, Any]:
        future = client.send_goal_async(goal)
        handle = _wait(future, 15.0)
        assert handle.accepted, "goal not accepted"
        result = handle.get_result_async()
        if cancel_after_s is not None:
            time.sleep(cancel_after_s)
            _wait(handle.cancel_goal_async(), 10.0)
        response = _wait(result, timeout_s)
        return int(response.status), response.result

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=5.0)


def _wait(future: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while not future.done():
        assert time.monotonic() < deadline, "no answer in time"
        time.sleep(0.01)
    return future.result()


def _eventually(read: Any, ok: Any, timeout_s: float = 3.0) -> Any:
    """``read()`` until ``ok`` holds or the time is up; the last value either way (the caller asserts)."""
    deadline = time.monotonic() + timeout_s
    value = read()
    while not ok(value) and time.monotonic() < deadline:
        time.sleep(0.02)
        value = read()
    return value


@pytest.fixture(scope="module")
def client(sim: RosProcess) -> Iterator[Client]:
    c = Client()
    try:
        yield c
    finally:
        c.close()


SUCCEEDED, CANCELED, ABORTED = 4, 5, 6


def test_joint_states_come_at_fifty_hertz_with_every_joint(client: Client) -> None:
    with client._lock:
        start = len(client.states)
    time.sleep(2.0)
    with client._lock:
        window = client.states[start:]
    rate = (len(window) - 1) / (window[-1][0] - window[0][0])
    assert rate >= 45.0, f"joint states at {rate:.1f} Hz"
    assert set(JOINTS) <= set(window[-1][1]) and "panda_finger_joint1" in window[-1][1]


def test_a_plain_goal_moves_the_arm_and_succeeds(client: Client) -> None:
    from control_msgs.action import FollowJointTrajectory

    q0 = client.joints()
    q1 = q0.copy()
    q1[0] += 0.25
    q1[5] -= 0.15
    # positions only, first point after time 0: the controller starts from where the arm is
    status, result = client.send(client.arm, client.trajectory_goal([(0.8, (q0 + q1) / 2), (1.6, q1)]))
    assert status == SUCCEEDED and result.error_code == FollowJointTrajectory.Result.SUCCESSFUL, result.error_string
    reached = _eventually(client.joints, lambda q: np.allclose(q, q1, atol=0.02))
    assert np.allclose(reached, q1, atol=0.02), (reached, q1)
    # joint order is the goal's, not the controller's
    back = list(reversed(range(7)))
    status, result = client.send(client.arm, client.trajectory_goal([(1.2, q0[back])], [JOINTS[i] for i in back]))
    assert status == SUCCEEDED, result.error_string
    reached = _eventually(client.joints, lambda q: np.allclose(q, q0, atol=0.02))
    assert np.allclose(reached, q0, atol=0.02), (reached, q0)


def test_a_goal_outside_the_joint_limits_is_refused_with_invalid_goal(client: Client) -> None:
    from control_msgs.action import FollowJointTrajectory

    q0 = client.joints()
    bad = q0.copy()
    bad[3] = 0.5  # panda_joint4 must stay below 0
    status, result = client.send(client.arm, client.trajectory_goal([(1.0, bad)]))
    assert status == ABORTED and result.error_code == FollowJointTrajectory.Result.INVALID_GOAL
    assert "panda_joint4" in result.error_string and "limits" in result.error_string
    assert np.allclose(client.joints(), q0, atol=1e-3), "a refused goal moves nothing"


def test_a_goal_naming_other_joints_is_refused_with_invalid_joints(client: Client) -> None:
    from control_msgs.action import FollowJointTrajectory

    names = [*JOINTS[:6], "elbow_joint"]
    status, result = client.send(client.arm, client.trajectory_goal([(1.0, client.joints())], names))
    assert status == ABORTED and result.error_code == FollowJointTrajectory.Result.INVALID_JOINTS
    status, result = client.send(client.arm, client.trajectory_goal([(1.0, client.joints()), (0.5, client.joints())]))
    assert status == ABORTED and result.error_code == FollowJointTrajectory.Result.INVALID_GOAL, "time must increase"


def test_cancel_stops_the_arm_short_of_its_goal(client: Client) -> None:
    q0 = client.joints()
    q1 = q0.copy()
    q1[0] -= 0.8
    status, _ = client.send(client.arm, client.trajectory_goal([(3.0, q1)]), cancel_after_s=1.0)
    assert status == CANCELED
    time.sleep(0.3)
    stopped = client.joints()
    assert q1[0] + 0.1 < stopped[0] < q0[0] - 0.05, f"stopped at {stopped[0]:.3f} between {q0[0]:.3f} and {q1[0]:.3f}"
    time.sleep(0.5)
    assert abs(client.joints()[0] - stopped[0]) < 0.01, "the arm holds where it stopped"
    status, _ = client.send(client.arm, client.trajectory_goal([(1.5, q0)]))
    assert status == SUCCEEDED


def test_the_gripper_closes_and_opens(client: Client) -> None:
    from control_msgs.action import GripperCommand

    close = GripperCommand.Goal()
    close.command.position, close.command.max_effort = 0.0, 40.0
    status, result = client.send(client.gripper, close)
    assert status == SUCCEEDED and result.reached_goal and not result.stalled
    assert result.position < 0.003
    # The result and /joint_states are separate streams: on a loaded machine the states showing the
    # closed fingers may come a moment after the result.
    finger = _eventually(client.finger, lambda f: f < 0.003)
    assert finger < 0.003, f"the joint states show the fingers at {finger:.4f}"
    open_ = GripperCommand.Goal()
    open_.command.position, open_.command.max_effort = 0.04, 40.0
    status, result = client.send(client.gripper, open_)
    assert status == SUCCEEDED and result.reached_goal
    finger = _eventually(client.finger, lambda f: abs(f - 0.04) < 0.003)
    assert abs(finger - 0.04) < 0.003, f"the joint states show the fingers at {finger:.4f}"


def test_a_trajectory_into_the_table_stops_on_contact(client: Client, tmp_path: Path) -> None:
    """The contact reflex: the goal aborts with PATH_TOLERANCE_VIOLATED and a 'contact: ' reason."""
    from control_msgs.action import FollowJointTrajectory

    from manipulation.motion import RobotModel
    from sim.robot import panda_description

    robot = RobotModel(panda_description())
    q0 = client.joints()
    pose = robot.gripper_pose(q0)
    pose[2, 3] = -0.05  # 5 cm into the table
    solution = robot.solve_ik(pose, q0)
    assert solution.ok, solution
    status, result = client.send(client.arm, client.trajectory_goal([(3.0, solution.positions)]))
    assert status == ABORTED and result.error_code == FollowJointTrajectory.Result.PATH_TOLERANCE_VIOLATED
    assert result.error_string.startswith("contact: "), result.error_string
    held = client.joints()
    assert robot.gripper_pose(held)[2, 3] > -0.01, "stopped at the table top"
    status, _ = client.send(client.arm, client.trajectory_goal([(2.0, q0)]))
    assert status == SUCCEEDED


# ---------------------------------------------------------------------------------------------- the console's client
class ConsoleArm:
    """The console's own client (``ros.arm_client.RosArm``) on a context, node and executor of its own,
    built before the executor spins: rclpy's action clients must be created before their node is spun
    on another thread (one added while a wait is being prepared has no lock yet and kills that thread)."""

    def __init__(self, name: str, **config: Any) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ros.arm_client import RosArm
        from ros.arm_config import ArmConfig
        from ros.cell import arm_description

        ros_env()
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        arm_config = ArmConfig(**config)
        self.arm = RosArm(self.node, arm_config, arm_description(arm_config))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=_spin_until_shutdown, args=(self.executor, self.context), daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.context.try_shutdown()
        self.thread.join(timeout=5.0)


@pytest.fixture(scope="module")
def ros_arm(sim: RosProcess) -> Iterator[Any]:
    console = ConsoleArm("console_arm_client", goal_timeout_margin_s=0.05)
    try:
        console.arm.wait_until_available(15.0)
        yield console.arm
    finally:
        console.close()


def _line(arm: Any, delta: np.ndarray, seconds: float) -> Any:
    from core.trajectory import JointTrajectory

    q0 = arm.arm_positions()
    zeros = np.zeros((2, 7))
    return JointTrajectory(tuple(JOINTS), np.array([0.0, seconds]), np.vstack([q0, q0 + delta]), zeros, zeros)


def test_a_goal_past_its_time_is_cancelled_and_reported(sim: RosProcess) -> None:
    """A controller that never answers (a plain server here, which runs until it is cancelled):
    the console's client cancels the goal after its duration plus the margin, and says so."""
    import rclpy
    from control_msgs.action import FollowJointTrajectory
    from rclpy.action.server import ActionServer, CancelResponse, ServerGoalHandle
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    cancelled = threading.Event()

    def execute(goal_handle: ServerGoalHandle) -> Any:
        deadline = time.monotonic() + 15.0
        while not goal_handle.is_cancel_requested and time.monotonic() < deadline:
            time.sleep(0.01)
        if goal_handle.is_cancel_requested:
            cancelled.set()
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return FollowJointTrajectory.Result()

    # The stalling controller lives on a node and executor of its own: its execute callback blocks.
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node("stalling_controller", context=context)
    ActionServer(node, FollowJointTrajectory, "stalling_controller/follow_joint_trajectory",
                 execute_callback=execute, callback_group=ReentrantCallbackGroup(),
                 cancel_callback=lambda _handle: CancelResponse.ACCEPT)  # type: ignore[arg-type,return-value]
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    console = ConsoleArm("stalled_console_client", arm_controller="stalling_controller", goal_timeout_margin_s=0.3)
    try:
        arm = console.arm
        arm.wait_until_available(15.0)
        # The client seeing the server is half of discovery: until the server's side sees the client too,
        # its answer to the goal can be dropped (rmw: "failed to send response (timeout)"), and the test
        # would measure discovery instead of the timeout it is about.
        discovered = time.monotonic() + 15.0
        while node.count_clients("/stalling_controller/follow_joint_trajectory/_action/send_goal") < 1:
            assert time.monotonic() < discovered, "the stalling controller never saw the console's client"
            time.sleep(0.05)
        started = time.monotonic()
        result = arm.follow_trajectory(_line(arm, np.array([0.2, 0, 0, 0, 0, 0, 0]), 0.5))
        took = time.monotonic() - started
    finally:
        console.close()
        context.try_shutdown()
        spinner.join(timeout=5.0)
    assert result.status == "aborted" and "no result within 0.8 s" in result.reason, result
    assert cancelled.is_set(), "the goal was cancelled on the controller"
    assert 0.8 <= took < 5.0, f"waited {took:.1f} s"


def test_stop_motion_cancels_the_running_goal(ros_arm: Any) -> None:
    from ros.arm_client import RosArm

    assert isinstance(ros_arm, RosArm)
    threading.Timer(0.8, ros_arm.stop_motion).start()
    result = ros_arm.follow_trajectory(_line(ros_arm, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.6]), 3.0))
    assert result.status == "aborted" and "cancel" in result.reason.lower(), result
    stop = threading.Event()
    threading.Timer(0.8, stop.set).start()
    result = ros_arm.follow_trajectory(_line(ros_arm, np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -0.6]), 3.0), stop=stop)
    assert result.status == "stopped" and "at rest" in result.reason, result


def test_the_client_reads_a_contact_abort_as_contact(ros_arm: Any) -> None:
    from manipulation.motion import RobotModel

    robot = RobotModel(ros_arm.describe_arm())
    q0 = ros_arm.arm_positions()
    pose = robot.gripper_pose(q0)
    pose[2, 3] = -0.05
    below = robot.solve_ik(pose, q0)
    assert below.ok
    from core.trajectory import JointTrajectory

    zeros = np.zeros((2, 7))
    down = JointTrajectory(tuple(JOINTS), np.array([0.0, 3.0]), np.vstack([q0, below.positions]), zeros, zeros)
    result = ros_arm.follow_trajectory(down, guarded=True)
    assert result.status == "contact" and "touched" in result.reason, result
    up = JointTrajectory(tuple(JOINTS), np.array([0.0, 2.0]), np.vstack([ros_arm.arm_positions(), q0]), zeros, zeros)
    assert ros_arm.follow_trajectory(up).status in ("succeeded", "aborted")
