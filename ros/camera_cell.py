"""A work cell whose camera is a ROS 2 stream and whose arm is a sim (``pick-console --camera ros``).

:class:`RosCameraCell` subscribes to the camera topics of :mod:`ros.names` (as ``pick-console ros-sim``
publishes them, or any RGB-D camera with registered depth, camera info and a ``world`` pose) on its own
rclpy context and executor thread, and ``capture()`` returns the latest synchronised frame. Everything
else (fixtures, regions, reachability, the tray, joints, execution) is the delegate sim's.

Judging a pick needs to know which sim object the operator's mask covers, and frames from a topic carry
no ground-truth segmentation: ``execute`` takes it from the delegate's own render of the same camera,
and refuses (TargetError) when the stream's camera is not the sim's (another pose or size), since the
mask would then name the wrong object. The stream's scene (``cell/scene``) is checked against the
delegate's seed and a mismatch is logged: picking in one sim does not move the objects of the other,
so keep ``ros-sim`` and the console on the same seed, and expect the stream to show the object still on
the table after the console's own arm picked it (the console's arm sim is not the streaming sim).
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import numpy.typing as npt
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from core.arm import ArmDescription
from core.cell import (
    Box,
    CellUnavailable,
    Fixture,
    LiftPlanner,
    PhaseCallback,
    PickOutcome,
    PickTarget,
    StepCallback,
    TargetError,
)
from core.frames import RGBDFrame
from core.grasp import PickPlan
from core.trajectory import PickMotion
from ros import conversions as cv
from ros.names import (
    CAMERA_INFO_TOPIC,
    CAMERA_POSE_TOPIC,
    DEPTH_TOPIC,
    RGB_TOPIC,
    SCENE_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
)
from ros.sync import LATCHED_QOS, FrameAssembler, FrameSet, camera_qos
from sim import SimWorld

FloatArray = npt.NDArray[np.float64]


class CameraStreamError(CellUnavailable):
    """No usable frame arrived from the camera topics in time (the message says what to check)."""


class RosCameraStream:
    """:class:`core.cell.Camera` from the camera topics on ``node`` (whose executor the caller spins):
    ``capture()`` returns the latest synchronised frame.

    timeout_s: how long ``capture`` waits for a frame. max_age_s: a frame older than this (by arrival)
    is not returned; ``capture`` waits for a newer one. on_scene: called with ``cell/scene``'s JSON.
    """

    def __init__(
        self,
        node: Node,
        *,
        timeout_s: float = 10.0,
        max_age_s: float = 2.0,
        slop_s: float = 0.0,
        best_effort: bool = False,
        on_scene: Callable[[dict[str, object]], None] | None = None,
    ) -> None:
        self.timeout_s = float(timeout_s)
        self.max_age_s = float(max_age_s)
        self._cond = threading.Condition()
        self._latest: tuple[float, RGBDFrame] | None = None
        self._last_error: str | None = None
        self.frames_received = 0
        self.frames_rejected = 0
        self.scene: dict[str, object] = {}
        self._on_scene_cb = on_scene
        self._assembler = FrameAssembler(slop_s=slop_s)
        self._reported_pose: np.ndarray | None = None
        sensor = camera_qos(best_effort=best_effort)
        node.create_subscription(Image, RGB_TOPIC, self._on_rgb, sensor)
        node.create_subscription(Image, DEPTH_TOPIC, self._on_depth, sensor)
        node.create_subscription(CameraInfo, CAMERA_INFO_TOPIC, self._assembler.add_info, sensor)
        node.create_subscription(PoseStamped, CAMERA_POSE_TOPIC, self._assembler.add_pose, sensor)
        node.create_subscription(TFMessage, TF_STATIC_TOPIC, self._assembler.add_tf, LATCHED_QOS)
        node.create_subscription(TFMessage, TF_TOPIC, self._assembler.add_tf, 10)
        node.create_subscription(String, SCENE_TOPIC, self._on_scene, LATCHED_QOS)

    def fail(self, reason: str) -> None:
        """The stream is gone (its executor stopped): ``capture`` says why."""
        with self._cond:
            self._last_error = reason
            self._cond.notify_all()

    def _accept(self, frames: FrameSet | None) -> None:
        if frames is None:
            return
        try:
            frame = FrameAssembler.to_frame(frames)
        except cv.FrameError as exc:
            with self._cond:
                self.frames_rejected += 1
                self._last_error = str(exc)
            return
        with self._cond:
            self.frames_received += 1
            self._latest = (time.monotonic(), frame)
            self._last_error = None
            self._cond.notify_all()

    def _on_rgb(self, msg: Image) -> None:
        self._accept(self._assembler.add_rgb(msg))

    def _on_depth(self, msg: Image) -> None:
        self._accept(self._assembler.add_depth(msg))

    def _on_scene(self, msg: String) -> None:
        try:
            scene = json.loads(msg.data) if msg.data else {}
        except json.JSONDecodeError:
            return
        self.scene = dict(scene) if isinstance(scene, dict) else {}
        if self._on_scene_cb is not None:
            self._on_scene_cb(self.scene)

    def frame_age_s(self) -> float:
        """Seconds since the latest frame arrived (inf when none has)."""
        with self._cond:
            return float("inf") if self._latest is None else time.monotonic() - self._latest[0]

    def report_camera_pose(self, cam_to_world: npt.ArrayLike | None) -> None:
        """Give every frame from now on ``cam_to_world`` (a calibration's answer, ``--camera-pose FILE``)
        in place of the pose the topics carry; None: the topics' pose again."""
        pose = None if cam_to_world is None else np.asarray(cam_to_world, dtype=np.float64).copy()
        if pose is not None and (pose.shape != (4, 4) or not np.all(np.isfinite(pose))):
            raise ValueError("a reported camera pose must be a finite 4x4 cam_to_world")
        with self._cond:
            self._reported_pose = pose

    def capture(self) -> RGBDFrame:
        """The latest synchronised frame from the topics (waits up to ``timeout_s`` for a fresh one)."""
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while True:
                if self._latest is not None and time.monotonic() - self._latest[0] <= self.max_age_s:
                    frame = self._latest[1]
                    if self._reported_pose is None:
                        return frame
                    return replace(frame, cam_to_world=self._reported_pose.copy(),
                                   meta={**frame.meta, "camera_pose": "reported"})
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.1))
            why = self._last_error or "no frames"
        raise CameraStreamError(
            f"no camera frame from /{RGB_TOPIC} + /{DEPTH_TOPIC} (+ /{CAMERA_INFO_TOPIC}, /{CAMERA_POSE_TOPIC}) "
            f"within {self.timeout_s:.0f} s ({why}): is `pick-console ros-sim` (or a camera) running on this "
            "ROS_DOMAIN_ID?"
        )


class RosCameraCell:
    """Camera from ROS 2 topics, everything else from ``delegate`` (a :class:`sim.SimWorld`, closed with this cell).

    timeout_s: how long ``capture`` waits for a frame. max_age_s: a frame older than this (by arrival)
    is not returned; ``capture`` waits for a newer one. namespace: where the camera topics live.
    """

    def __init__(
        self,
        delegate: SimWorld,
        *,
        timeout_s: float = 10.0,
        max_age_s: float = 2.0,
        namespace: str = "",
        node_name: str = "pick_console_camera",
        slop_s: float = 0.0,
        best_effort: bool = False,
    ) -> None:
        self.delegate = delegate
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        try:
            self._node = rclpy.create_node(node_name, namespace=namespace or None, context=self._context)
            self.log = self._node.get_logger()
            self.stream = RosCameraStream(
                self._node, timeout_s=timeout_s, max_age_s=max_age_s, slop_s=slop_s, best_effort=best_effort,
                on_scene=self._on_scene,
            )
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self._node)
        except BaseException:
            self._context.try_shutdown()
            raise
        self._thread = threading.Thread(target=self._spin, name="ros-camera-cell", daemon=True)
        self._thread.start()

    @property
    def frames_received(self) -> int:
        return self.stream.frames_received

    @property
    def scene(self) -> dict[str, object]:
        return self.stream.scene

    # ------------------------------------------------------------------ ROS side
    def _spin(self) -> None:
        try:
            while self._context.ok():
                self._executor.spin_once(timeout_sec=0.1)
        except ExternalShutdownException:
            pass
        except Exception as exc:  # keep the console alive; capture() reports the stream as gone
            self.stream.fail(f"ROS executor stopped: {type(exc).__name__}: {exc}")

    def _on_scene(self, scene: dict[str, object]) -> None:
        seed = scene.get("seed")
        own = getattr(getattr(self.delegate, "spec", None), "seed", None)
        if seed is not None and own is not None and seed != own:
            self.log.warning(
                f"the camera stream shows sim scene seed {seed}, this console's arm sim is seed {own}: "
                "detections will not match the objects the arm can pick"
            )

    # ------------------------------------------------------------------ WorkCell
    @property
    def table_height(self) -> float:
        return self.delegate.table_height

    @property
    def sim_time_s(self) -> float:
        return self.delegate.sim_time_s

    def capture(self) -> RGBDFrame:
        """The latest synchronised frame from the topics (waits up to ``timeout_s`` for a fresh one)."""
        return self.stream.capture()

    def report_camera_pose(self, cam_to_world: npt.ArrayLike | None) -> None:
        """Stamp the stream's frames with ``cam_to_world``, and the delegate sim's, which judges a pick
        by comparing its own frame with the stream's."""
        self.stream.report_camera_pose(cam_to_world)
        self.delegate.report_camera_pose(cam_to_world)

    def fixture_boxes(self) -> tuple[Box, ...]:
        return self.delegate.fixture_boxes()

    def fixtures(self) -> tuple[Fixture, ...]:
        return self.delegate.fixtures()

    def describe_arm(self) -> ArmDescription:
        return self.delegate.describe_arm()

    def named_regions(self) -> dict[str, Box]:
        return self.delegate.named_regions()

    def reachability_check(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        return self.delegate.reachability_check(pose)

    def place_position(self) -> FloatArray:
        return self.delegate.place_position()

    def joint_names(self) -> list[str]:
        return self.delegate.joint_names()

    def joint_positions(self) -> FloatArray:
        return self.delegate.joint_positions()

    def robot_description(self) -> Path:
        return self.delegate.robot_description()

    def execute(
        self,
        plan: PickPlan,
        target: PickTarget,
        motion: PickMotion,
        *,
        on_step: StepCallback | None = None,
        on_phase: PhaseCallback | None = None,
        stop: threading.Event | None = None,
        lift_from: LiftPlanner | None = None,
    ) -> PickOutcome:
        """Run the motion on the delegate sim, judged on the sim object under the target's mask (the
        segmentation comes from the delegate's render of the same camera)."""
        seen = target.frame
        own = self.delegate.capture()
        if own.depth.shape != seen.depth.shape:
            raise TargetError(
                f"the stream's camera is {seen.depth.shape[1]}x{seen.depth.shape[0]} and the sim's "
                f"{own.depth.shape[1]}x{own.depth.shape[0]}: cannot tell which sim object the mask covers"
            )
        offset = float(np.abs(np.asarray(own.cam_to_world) - np.asarray(seen.cam_to_world)).max())
        if offset > 1e-3:
            raise TargetError(
                f"the stream's camera pose differs from the sim camera's (by {offset:.3f}): cannot tell "
                "which sim object the mask covers"
            )
        judged = PickTarget(frame=own, mask=target.mask, label=target.label)
        return self.delegate.execute(plan, judged, motion, on_step=on_step, on_phase=on_phase, stop=stop,
                                     lift_from=lift_from)

    def close(self) -> None:
        """Stop the ROS side and close the delegate sim (idempotent)."""
        if self._context.ok():
            self._context.try_shutdown()
        self._thread.join(timeout=5.0)
        try:
            self._executor.shutdown(timeout_sec=1.0)
            self._node.destroy_node()
        except Exception:  # already torn down with the context
            pass
        self.delegate.close()
