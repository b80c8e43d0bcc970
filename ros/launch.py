"""Run the ROS 2 side as processes: the sim (camera, arm, pick action), the detection node, a pick client.

``ros.cli`` parses the command lines and calls these; tests and benchmarks call them through
that CLI in subprocesses. Each function owns one rclpy context, spins until Ctrl+C / SIGTERM (rclpy's
signal handlers shut the context down) or ``duration_s``, and cleans up.

Discovery stays on this machine unless the environment says otherwise: when neither
``ROS_AUTOMATIC_DISCOVERY_RANGE`` nor ``ROS_LOCALHOST_ONLY`` is set, :func:`default_discovery` sets the
range to LOCALHOST (the console binds 127.0.0.1 by default for the same reason); set
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` to reach other machines.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from ros._require import require_ros

ExecutorKind = Literal["events", "single"]
"""How a one-thread node dispatches its callbacks (see :func:`make_executor`)."""


FASTDDS_PROFILE = Path(__file__).with_name("fastdds_localhost.xml")
"""Shared memory plus UDP on loopback for Fast DDS (why: the file's comment)."""
_PROFILE_VARIABLES = ("FASTDDS_DEFAULT_PROFILES_FILE", "FASTRTPS_DEFAULT_PROFILES_FILE")


def default_discovery(environ: MutableMapping[str, str] | None = None) -> None:
    """Keep DDS on this machine unless the user chose otherwise (before rclpy.init): discovery on
    localhost, and Fast DDS's transports set to shared memory plus UDP on loopback
    (:data:`FASTDDS_PROFILE`) when the user has no Fast DDS profile of their own."""
    env = os.environ if environ is None else environ
    if "ROS_AUTOMATIC_DISCOVERY_RANGE" not in env and "ROS_LOCALHOST_ONLY" not in env:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if env.get("ROS_AUTOMATIC_DISCOVERY_RANGE") == "LOCALHOST" and not any(v in env for v in _PROFILE_VARIABLES):
        env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)


def _spin(executor: Any, context: Any, duration_s: float | None, until: Callable[[], bool] | None = None) -> None:
    from rclpy.executors import ExternalShutdownException

    deadline = None if duration_s is None else time.monotonic() + duration_s
    # The shutdown signal raises KeyboardInterrupt wherever the main thread is, which may be between
    # spins (in ``context.ok()`` or ``until()``) as well as in one, so the whole loop is guarded.
    try:
        while context.ok():
            if deadline is not None and time.monotonic() >= deadline:
                break
            if until is not None and until():
                break
            try:
                executor.spin_once(timeout_sec=0.1)
            except RuntimeError:
                # A SIGINT that lands while rclpy converts a taken message surfaces as pybind11's
                # "Unable to convert call argument" RuntimeError; after a shutdown signal it is the shutdown.
                if context.ok() and not _signalled():
                    raise
                break
    except (KeyboardInterrupt, ExternalShutdownException):
        return


_SIGNALLED = [False]


def _note_signals() -> None:
    """Remember a SIGINT / SIGTERM (chained before rclpy's own handlers, which rclpy.init installs)."""
    import signal

    for signum in (signal.SIGINT, signal.SIGTERM):
        previous = signal.getsignal(signum)

        def handler(num: int, frame: Any, previous: Any = previous) -> None:
            _SIGNALLED[0] = True
            if callable(previous):
                previous(num, frame)
            elif num == signal.SIGINT:
                raise KeyboardInterrupt

        signal.signal(signum, handler)


def _terminate_as_interrupt() -> None:
    """Make SIGTERM stop a command as Ctrl+C does (call after ``rclpy.init``): it is what ``ros2
    launch``, systemd and container runtimes send, and rclpy's own handlers leave it to the default,
    which a process spinning in native code does not act on promptly. The handler rclpy.init left
    in place runs first (it shuts the contexts down); then the spin loop is interrupted."""
    import signal

    previous = signal.getsignal(signal.SIGTERM)

    def handler(num: int, frame: Any) -> None:
        _SIGNALLED[0] = True
        if callable(previous) and previous not in (signal.SIG_DFL, signal.SIG_IGN):
            previous(num, frame)
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, handler)


def _signalled() -> bool:
    return _SIGNALLED[0]


def _threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(int(threads))


@dataclass
class SimOptions:
    seed: int = 0
    objects: int = 6
    graspable_only: bool = False
    entries: tuple[str, ...] | None = None
    """Catalog names to place instead of a drawn set (``sim.SceneSpec.entries``)."""
    rate_hz: float = 15.0
    joint_rate_hz: float = 50.0
    always_render: bool = False
    pick: bool = True
    model: str | None = None
    """The detector backend (``perception.make_encoder`` spec); None: the default one."""
    threshold: float | None = None
    white_balance: bool = True
    """Correct the camera's exposure and colour cast from the table (``perception.white_balance``)."""
    threads: int | None = None
    duration_s: float | None = None
    use_egl: bool | None = None
    controllers: bool = True
    """Serve FollowJointTrajectory and GripperCommand on the arm (``ros.controllers``)."""
    arm_config: str | None = None
    """The controllers' and joints' names (``ros.arm_config``); None: MoveIt's Panda names."""
    realtime: bool = True
    """Run the arm's goals in step with the wall clock (False: as fast as the sim computes)."""
    camera_pose: str | None = None
    """A camera-pose file whose pose the frames, ``camera/pose`` and ``/tf_static`` carry; None: the sim's truth."""
    calibration_board: bool = False
    """A ChArUco board (``calibration.board.BoardSpec``) for ``pick-console calibrate --arm ros``: fixed to the
    hand, or lying on the table in the wrist camera's view with ``wrist_camera``."""
    wrist_camera: bool = False
    """Stream a camera riding on the hand (``calibration.sim_eye_in_hand.WristCamera``: its mount moved by the
    seed) instead of the fixed one; ``camera_pose`` then names an eye-in-hand file, the mount the frames'
    poses are built from (None: the mount as designed)."""


def _wrist_camera(world: Any, options: SimOptions) -> Any:
    """The ``wrist_camera`` option's camera on ``world`` (a SimWorld): the seed's true mount, and the mount
    the frames' poses are built from (``camera_pose``'s eye-in-hand file, else the mount as designed)."""
    from dataclasses import replace

    from calibration.sim_eye_in_hand import (
        EyeInHandConfig,
        WristCamera,
        hand_in_gripper,
        nominal_camera_in_hand,
        true_camera_in_hand,
    )
    from calibration.solve import invert
    from core.camera_pose import load_camera_pose

    config = EyeInHandConfig(seed=options.seed)
    believed = nominal_camera_in_hand()
    if options.camera_pose is not None:
        believed = invert(hand_in_gripper(world)) @ load_camera_pose(options.camera_pose).camera_in_parent
    return WristCamera(world, replace(config.camera, noise_seed=options.seed), true_camera_in_hand(config), believed)


def run_sim(options: SimOptions, *, ready: Callable[[str], None] | None = None) -> int:
    """``pick-console ros-sim``: a seeded SimWorld published as topics, with the pick action served on it."""
    require_ros()
    default_discovery()
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor

    from perception import Detector, make_encoder
    from pipeline import PickPipeline
    from ros.pick_action import PickActionServer
    from ros.sim_publisher import SimPublisher
    from sim import SceneSpec, SimWorld

    _threads(options.threads)
    spec = SceneSpec(seed=options.seed, num_objects=options.objects, graspable_only=options.graspable_only,
                     entries=options.entries)
    world = SimWorld(spec, use_egl=options.use_egl)
    if options.camera_pose is not None and not options.wrist_camera:
        from core.camera_pose import load_camera_pose

        world.report_camera_pose(load_camera_pose(options.camera_pose).cam_to_world)
    board_dir = None
    if options.calibration_board:
        import tempfile

        from calibration.board import BoardSpec
        from calibration.sim import attach_board
        from calibration.sim_eye_in_hand import place_board

        board_dir = tempfile.TemporaryDirectory(prefix="ros-sim-charuco-")
        (place_board if options.wrist_camera else attach_board)(world, BoardSpec(), Path(board_dir.name))
    wrist = _wrist_camera(world, options) if options.wrist_camera else None
    context = Context()
    _note_signals()
    rclpy.init(context=context)
    _terminate_as_interrupt()
    detector = None
    try:
        node = rclpy.create_node("pick_console_sim", context=context)
        scene = {"seed": options.seed, "objects": options.objects, "graspable_only": options.graspable_only,
                 "names": [o.entry.name for o in world.objects]}
        publisher = SimPublisher(
            node, world, rate_hz=options.rate_hz, joint_rate_hz=options.joint_rate_hz,
            always_render=options.always_render, scene=scene,
            capture=None if wrist is None else wrist.capture, camera_moves=wrist is not None,
        )
        controllers = None
        if options.controllers:
            from ros.arm_config import load_arm_config
            from ros.controllers import SimArmControllers

            arm_config = load_arm_config(options.arm_config)
            publisher.add_static_transform(world.describe_arm().base_pose, arm_config.world_frame, arm_config.base_frame)
            controllers = SimArmControllers(node, world, publisher, arm_config, realtime=options.realtime)
        if options.pick:
            encoder = make_encoder(options.model)
            detector = Detector(encoder, threshold=options.threshold, white_balance=options.white_balance)
            PickActionServer(
                node, PickPipeline(world, detector),
                on_begin=publisher.begin_pick, on_end=publisher.end_pick, on_step=publisher.on_step,
            )
        executor = MultiThreadedExecutor(num_threads=3, context=context)
        executor.add_node(node)
        message = (
            f"ros-sim ready: seed {options.seed}, {len(world.objects)} objects "
            f"({', '.join(scene['names'])}), {'wrist ' if wrist is not None else ''}camera at {options.rate_hz:g} Hz "
            "on /camera/color/image_raw"
            + (", pick action on /pick" if options.pick else "")
            + (f", controllers on /{controllers.config.trajectory_action} and /{controllers.config.gripper_action}"
               if controllers is not None else "")
            + f" (ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})"
        )
        node.get_logger().info(message)
        if ready is not None:
            ready(message)
        _spin(executor, context, options.duration_s)
        node.get_logger().info(f"ros-sim: {publisher.frames_published} frames published, {publisher.renders} renders")
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    finally:
        context.try_shutdown()
        if detector is not None:
            detector.close()
        world.close()
        if board_dir is not None:
            board_dir.cleanup()
    return 0


@dataclass
class DetectOptions:
    query: str = ""
    model: str | None = None
    """The detector backend (``perception.make_encoder`` spec); None: the default one."""
    threshold: float | None = None
    white_balance: bool = True
    """Correct the camera's exposure and colour cast from the table (``perception.white_balance``)."""
    threads: int | None = None
    stats_period_s: float = 1.0
    slop_s: float = 0.0
    duration_s: float | None = None
    stats_json: str | None = None
    best_effort: bool = False
    executor: ExecutorKind = "events"


def make_executor(kind: ExecutorKind, context: Any) -> Any:
    """The rclpy executor for a node that is one thread of callbacks: ``events`` is rclpy's C++
    events executor (its callbacks are dispatched without rebuilding a Python wait set on every spin,
    which on a busy two-core machine is time taken from the detector's own thread); ``single`` the
    classic SingleThreadedExecutor (also the fallback where rclpy has no events executor)."""
    from rclpy.executors import SingleThreadedExecutor

    if kind == "events":
        try:
            from rclpy.experimental.events_executor import EventsExecutor
        except ImportError:
            return SingleThreadedExecutor(context=context)
        return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def run_detect(options: DetectOptions, *, ready: Callable[[str], None] | None = None) -> int:
    """``pick-console ros-detect``: the detection node until Ctrl+C (or ``duration_s``)."""
    require_ros()
    default_discovery()
    import rclpy
    from rclpy.context import Context

    from perception import Detector, make_encoder
    from ros.detect_node import DetectNode

    _threads(options.threads)
    encoder = make_encoder(options.model)
    detector = Detector(encoder, white_balance=options.white_balance)
    context = Context()
    _note_signals()
    rclpy.init(context=context)
    _terminate_as_interrupt()
    try:
        node = rclpy.create_node("pick_console_detect", context=context)
        logic = DetectNode(
            node, detector, query=options.query, threshold=options.threshold,
            stats_period_s=options.stats_period_s, slop_s=options.slop_s,
            best_effort=options.best_effort,
        )
        executor = make_executor(options.executor, context)
        executor.add_node(node)
        message = f"ros-detect ready: model '{encoder.name}', query '{logic.query}', threshold {detector.threshold:.2f}"
        node.get_logger().info(message)
        if ready is not None:
            ready(message)
        _spin(executor, context, options.duration_s)
        logic.close()
        summary = logic.stats_summary()
        node.get_logger().info("ros-detect totals: " + json.dumps(_json_safe(summary), sort_keys=True))
        if options.stats_json:
            with open(options.stats_json, "w") as f:
                json.dump(_json_safe(summary), f, indent=2, sort_keys=True)
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
    finally:
        context.try_shutdown()
        detector.close()
    return 0


@dataclass
class PickOptions:
    query: str
    timeout_s: float = 180.0
    server_timeout_s: float = 30.0
    cancel_after_phase: str | None = None
    grasp_pose: tuple[float, ...] | None = None
    """x y z qx qy qz qw (world frame) to override the grasp."""
    arm_config: str | None = None
    """``run_pick_here``: the arm's controller names (``ros.arm_config``)."""
    speed_scale: float | None = None
    """``run_pick_here``: None: ``core.trajectory.HARDWARE_SPEED_SCALE``."""
    model: str | None = None
    threshold: float | None = None
    white_balance: bool = True
    """Correct the camera's exposure and colour cast from the table (``perception.white_balance``)."""
    threads: int | None = None


def run_pick(options: PickOptions, *, out: Callable[[str], None] = print) -> int:
    """``pick-console ros-pick QUERY``: send one Pick goal, print each phase and the result (JSON).

    Exit status: 0 when the pick succeeded, 1 when it failed or was canceled, 2 when no server answered.
    """
    require_ros()
    default_discovery()
    import rclpy
    from pick_console_interfaces.action import Pick
    from rclpy.action.client import ActionClient
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from ros import conversions as cv
    from ros.names import PICK_ACTION

    context = Context()
    _note_signals()
    rclpy.init(context=context)
    _terminate_as_interrupt()
    try:
        node = rclpy.create_node("pick_console_pick_client", context=context)
        client = ActionClient(node, Pick, PICK_ACTION)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        if not client.wait_for_server(timeout_sec=options.server_timeout_s):
            out(f"error: no pick action server on /{PICK_ACTION} within {options.server_timeout_s:.0f} s "
                "(start `pick-console ros-sim`)")
            return 2
        goal = Pick.Goal(query=options.query)
        if options.grasp_pose is not None:
            x, y, z, qx, qy, qz, qw = (float(v) for v in options.grasp_pose)
            from core.geometry import pose_from_xyzw

            goal.use_grasp_override = True
            goal.grasp_pose = cv.pose_msg(pose_from_xyzw([x, y, z], [qx, qy, qz, qw]))
        phases: list[str] = []
        cancel_sent = threading.Event()
        handle_holder: list[Any] = []

        def on_feedback(feedback_msg: Any) -> None:
            phase = str(feedback_msg.feedback.phase)
            phases.append(phase)
            out(f"phase {feedback_msg.feedback.phase_index + 1}/{feedback_msg.feedback.phase_count}: {phase} "
                f"(sim {feedback_msg.feedback.sim_time_s:.2f} s)")
            if options.cancel_after_phase == phase and handle_holder and not cancel_sent.is_set():
                cancel_sent.set()
                out("canceling")
                handle_holder[0].cancel_goal_async()

        send = client.send_goal_async(goal, feedback_callback=on_feedback)
        executor.spin_until_future_complete(send, timeout_sec=options.server_timeout_s)
        handle = send.result()
        if handle is None or not handle.accepted:
            out(f"error: the pick goal '{options.query}' was rejected (another pick running?)")
            return 2
        handle_holder.append(handle)
        result_future = handle.get_result_async()
        executor.spin_until_future_complete(result_future, timeout_sec=options.timeout_s)
        response = result_future.result()
        if response is None:
            out(f"error: no result within {options.timeout_s:.0f} s")
            return 2
        result = response.result
        status = {4: "succeeded", 5: "canceled", 6: "aborted"}.get(int(response.status), str(response.status))
        out(json.dumps(result_to_dict(result) | {"status": status, "feedback": phases}, sort_keys=True))
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        return 0 if result.success else 1
    finally:
        context.try_shutdown()


def run_pick_here(options: PickOptions, *, out: Callable[[str], None] = print) -> int:
    """``pick-console ros-pick QUERY --arm ros``: the console's pipeline in this process, on the camera
    topics, driving the arm's controllers; prints each phase and the outcome from the sensors (JSON).
    Ctrl+C / SIGTERM stop the arm (its goals are cancelled) before the command ends.

    Exit status: 0 when the pick succeeded, 1 when it failed or was stopped, 2 when the cell did not answer.
    """
    require_ros()
    default_discovery()
    from core.cell import TargetError
    from core.geometry import pose_from_xyzw
    from core.trajectory import HARDWARE_SPEED_SCALE
    from manipulation import PlanError
    from manipulation.motion import MotionConfig
    from perception import Detector, QueryError, make_encoder
    from pipeline import PickPipeline
    from ros.arm_config import load_arm_config
    from ros.cell import ArmUnavailable, CameraStreamError, RosCell

    _threads(options.threads)
    stop = threading.Event()
    import signal

    def on_signal(num: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        out("stopping the arm")

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    try:
        cell = RosCell(load_arm_config(options.arm_config), wait_s=options.server_timeout_s)
    except (ArmUnavailable, CameraStreamError) as exc:
        out(f"error: {exc} (start `pick-console ros-sim`, or the arm's driver and camera)")
        return 2
    encoder = make_encoder(options.model)
    detector = Detector(encoder, threshold=options.threshold, white_balance=options.white_balance)
    speed = options.speed_scale if options.speed_scale is not None else HARDWARE_SPEED_SCALE
    pipeline = PickPipeline(cell, detector, motion=MotionConfig(speed_scale=speed))
    phases: list[str] = []

    def finish(payload: dict[str, Any], code: int) -> int:
        out(json.dumps(payload | {"feedback": phases}, sort_keys=True))
        return code

    try:
        try:
            queries = pipeline.parse_queries(options.query)
        except QueryError as exc:
            return finish({"success": False, "failed_phase": "detect", "failure": "bad_goal", "reason": str(exc)}, 1)
        if len(queries) != 1:
            return finish({"success": False, "failed_phase": "detect", "failure": "bad_goal",
                           "reason": "a pick names one object: one query, no ';'"}, 1)
        frame = pipeline.observe()
        result = pipeline.detect(frame, queries[0])
        if result.best is None:
            return finish({"success": False, "failed_phase": "detect", "failure": "no_detection",
                           "reason": f"nothing matches '{queries[0]}' above the threshold {result.threshold:.2f}"}, 1)
        target = pipeline.target_from_detection(frame, result, result.best)
        grasps = pipeline.plan(frame, target)
        if options.grasp_pose is not None:
            x, y, z, qx, qy, qz, qw = (float(v) for v in options.grasp_pose)
            grasp = pipeline.rescore(grasps, pose_from_xyzw([x, y, z], [qx, qy, qz, qw]))
            chosen = [grasp] if grasp.valid else []
        else:
            chosen = grasps.valid()[:1]
        if not chosen:
            return finish({"success": False, "failed_phase": "plan", "failure": "no_valid_grasp",
                           "reason": f"no valid grasp among {len(grasps.candidates)} candidates"}, 1)
        plan = pipeline.make_plan(chosen[0])
        check = pipeline.plan_motion(plan, target)
        out(f"motion: {check.reason}")
        if stop.is_set():
            return finish({"success": False, "failed_phase": "plan", "failure": "stopped",
                           "reason": "stopped before the arm moved"}, 1)

        def on_phase(phase: str) -> None:
            phases.append(phase)
            out(f"phase {phase}")
            if options.cancel_after_phase == phase:
                out("canceling")
                stop.set()

        outcome = pipeline.execute(plan, target, check=check, on_phase=on_phase, stop=stop)
        return finish(outcome.to_dict() | {"target_label": outcome.target_label}, 0 if outcome.success else 1)
    except (ArmUnavailable, CameraStreamError) as exc:
        return finish({"success": False, "failure": "cell_gone", "reason": str(exc)}, 2)
    except (PlanError, TargetError) as exc:
        return finish({"success": False, "failed_phase": "plan", "failure": "no_valid_grasp", "reason": str(exc)}, 1)
    finally:
        pipeline.close()
        detector.close()
        cell.close()


def result_to_dict(result: Any) -> dict[str, Any]:
    p = result.object_final_position
    return {
        "success": bool(result.success),
        "grasped": bool(result.grasped),
        "held_after_carry": bool(result.held_after_carry),
        "in_tray": bool(result.in_tray),
        "failed_phase": str(result.failed_phase) or None,
        "failure": str(result.failure) or None,
        "reason": str(result.reason),
        "target_label": str(result.target_label),
        "detection_score": float(result.detection_score),
        "sim_seconds": float(result.sim_seconds),
        "phases_completed": [str(v) for v in result.phases_completed],
        "object_final_position": [float(p.x), float(p.y), float(p.z)],
    }


def _json_safe(values: dict[str, Any]) -> dict[str, Any]:
    """NaN -> None, so the file is strict JSON."""
    return {k: (None if isinstance(v, float) and v != v else v) for k, v in values.items()}


def print_ready(message: str) -> None:
    print(message, flush=True)
    sys.stdout.flush()


@dataclass(frozen=True)
class CameraPoseOptions:
    path: str
    world_frame: str = "world"
    camera_frame: str | None = None
    """The child frame; None: the file's ``camera_frame``."""
    duration_s: float | None = None


def run_camera_pose(options: CameraPoseOptions, *, ready: Callable[[str], None] | None = None) -> int:
    """``pick-console ros-camera-pose FILE``: latch a calibration's camera pose on ``/tf_static`` as
    ``world_frame -> camera_frame`` (the fixed camera's ``cam_to_world``), the transform the console's
    ROS camera reads, until Ctrl+C / SIGTERM or ``duration_s``."""
    require_ros()
    default_discovery()
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from tf2_msgs.msg import TFMessage

    from core.camera_pose import load_camera_pose
    from ros import conversions as cv
    from ros.names import TF_STATIC_TOPIC
    from ros.sync import LATCHED_QOS

    pose = load_camera_pose(options.path)
    child = options.camera_frame or pose.camera_frame
    context = Context()
    _note_signals()
    rclpy.init(context=context)
    _terminate_as_interrupt()
    try:
        node = rclpy.create_node("pick_console_camera_pose", context=context)
        publisher = node.create_publisher(TFMessage, TF_STATIC_TOPIC, LATCHED_QOS)
        stamp = int(node.get_clock().now().nanoseconds)
        publisher.publish(TFMessage(transforms=[cv.transform_stamped(pose.cam_to_world, options.world_frame, child, stamp)]))
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        message = (f"ros-camera-pose ready: {options.world_frame} -> {child} on /{TF_STATIC_TOPIC} from {options.path} "
                   f"({pose.summary()}; ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')})")
        node.get_logger().info(message)
        if ready is not None:
            ready(message)
        _spin(executor, context, options.duration_s)
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
    finally:
        context.try_shutdown()
    return 0
