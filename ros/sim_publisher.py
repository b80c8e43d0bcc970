"""The sim's camera and arm as ROS 2 topics (``pick-console ros-sim``).

Published (relative names, see :mod:`ros.names`), every capture with one stamp:

- ``camera/color/image_raw`` sensor_msgs/Image rgb8, ``camera/aligned_depth_to_color/image_raw`` 32FC1
  metric depth (NaN where unknown), ``camera/color/camera_info`` (serves both: depth is registered to
  colour), ``camera/pose`` geometry_msgs/PoseStamped (the optical frame in ``world``);
- ``tf_static``: ``world`` -> ``camera_color_optical_frame`` (transient local);
- ``joint_states`` sensor_msgs/JointState at ``joint_rate_hz``, and at every executor report during a pick;
- ``cell/fixtures`` visualization_msgs/MarkerArray (transient local): the boxes perception masks out and the
  named regions, republished after every pick; ``cell/scene`` std_msgs/String JSON (transient local).

A static scene renders the same image every time, so by default a frame is rendered only when the sim
clock moved since the last render (the previous render is published again, with a new stamp, otherwise);
``always_render`` renders every frame. During a pick the sim's thread is busy with physics: frames and
joint states then come from the executor's step reports, which run on that thread and render there.

A wrist camera (``capture`` given, ``camera_moves``) moves with the hand, so its pose is not static: it
travels in ``camera/pose`` with every frame only, and ``tf_static`` carries no camera transform.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from core.cell import ExecutionStep
from core.frames import RGBDFrame
from ros import conversions as cv
from ros.names import (
    CAMERA_FRAME,
    CAMERA_INFO_TOPIC,
    CAMERA_POSE_TOPIC,
    DEPTH_TOPIC,
    FIXTURES_TOPIC,
    JOINT_STATES_TOPIC,
    RGB_TOPIC,
    SCENE_TOPIC,
    TF_STATIC_TOPIC,
    WORLD_FRAME,
)
from sim import SimWorld

SENSOR_QOS = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)
"""Reliable with a short history: best-effort and reliable subscribers both match, and a slow reader
never makes the publisher queue frames."""
LATCHED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SimPublisher:
    """Publishes one :class:`sim.SimWorld`'s camera and arm on ``node``.

    rate_hz: camera frames per second. joint_rate_hz: joint states per second while the arm rests.
    scene: what ``cell/scene`` says about the scene (seed, objects), as JSON. capture: where frames come
    from (default: the world's fixed camera, ``world.render``); camera_moves: the camera rides on the arm
    (see the module).
    """

    def __init__(
        self,
        node: Node,
        world: SimWorld,
        *,
        rate_hz: float = 15.0,
        joint_rate_hz: float = 50.0,
        always_render: bool = False,
        scene: Mapping[str, Any] | None = None,
        capture: Callable[[], RGBDFrame] | None = None,
        camera_moves: bool = False,
    ) -> None:
        if rate_hz <= 0 or joint_rate_hz <= 0:
            raise ValueError("rates must be positive")
        self.node = node
        self.world = world
        self.rate_hz = float(rate_hz)
        self.always_render = bool(always_render)
        self._capture = capture if capture is not None else world.render
        self.camera_moves = bool(camera_moves)
        self._lock = threading.Lock()
        self._picking = False
        self._cached: RGBDFrame | None = None
        self._cached_key: float | None = None
        self._last_frame_wall = 0.0
        self._tf_published_for: bytes | None = None
        self._camera_transform: Any = None
        self._static: dict[str, Any] = {}
        self.frames_published = 0
        self.renders = 0
        self.render_seconds = 0.0
        """How long a render takes (a running average; 0 before the first)."""
        self.joint_names = list(world.joint_names())

        self._rgb = node.create_publisher(Image, RGB_TOPIC, SENSOR_QOS)
        self._depth = node.create_publisher(Image, DEPTH_TOPIC, SENSOR_QOS)
        self._info = node.create_publisher(CameraInfo, CAMERA_INFO_TOPIC, SENSOR_QOS)
        self._pose = node.create_publisher(PoseStamped, CAMERA_POSE_TOPIC, SENSOR_QOS)
        self._joints = node.create_publisher(JointState, JOINT_STATES_TOPIC, QoSProfile(depth=10))
        self._tf_static = node.create_publisher(TFMessage, TF_STATIC_TOPIC, LATCHED_QOS)
        self._fixtures = node.create_publisher(MarkerArray, FIXTURES_TOPIC, LATCHED_QOS)
        self._scene = node.create_publisher(String, SCENE_TOPIC, LATCHED_QOS)
        self._scene_info = dict(scene or {})
        self._scene_revision = 0
        self.publish_scene()
        self.publish_fixtures()

        group = MutuallyExclusiveCallbackGroup()
        self._camera_timer = node.create_timer(1.0 / self.rate_hz, self._on_camera_timer, callback_group=group)
        # its own group: joint states keep their rate while a camera frame is being published
        self._joint_timer = node.create_timer(
            1.0 / float(joint_rate_hz), self._on_joint_timer, callback_group=MutuallyExclusiveCallbackGroup()
        )

    # ------------------------------------------------------------------ helpers
    def _now_ns(self) -> int:
        return int(self.node.get_clock().now().nanoseconds)

    def _frame(self) -> RGBDFrame:
        """The current picture: a fresh render when the sim clock moved (or always_render), else the last."""
        key = float(self.world.sim_time_s)
        with self._lock:
            if not self.always_render and self._cached is not None and self._cached_key == key:
                return self._cached
        started = time.monotonic()
        frame = self._capture()
        took = time.monotonic() - started
        with self._lock:
            self._cached, self._cached_key = frame, key
            self.renders += 1
            self.render_seconds = took if self.renders == 1 else 0.7 * self.render_seconds + 0.3 * took
        return frame

    def publish_frame(self, frame: RGBDFrame, ns: int | None = None) -> int:
        """Publish one capture (rgb, depth, camera info, pose; the static transform when it changed).
        Returns the stamp used (ns)."""
        ns = self._now_ns() if ns is None else int(ns)
        rgb, depth, info = cv.frame_to_messages(frame, ns, CAMERA_FRAME)
        pose = PoseStamped(header=cv.make_header(ns, WORLD_FRAME), pose=cv.pose_msg(frame.cam_to_world))
        key = np.asarray(frame.cam_to_world, dtype=np.float64).tobytes()
        if key != self._tf_published_for and not self.camera_moves:
            self._tf_published_for = key
            self._camera_transform = cv.transform_stamped(frame.cam_to_world, WORLD_FRAME, CAMERA_FRAME, ns)
            self._publish_static()
        self._pose.publish(pose)
        self._info.publish(info)
        self._depth.publish(depth)
        self._rgb.publish(rgb)
        with self._lock:
            self.frames_published += 1
            self._last_frame_wall = time.monotonic()
        return ns

    def add_static_transform(self, pose: np.ndarray, parent: str, child: str) -> None:
        """Latch ``child``'s pose in ``parent`` on ``tf_static`` beside the camera's (one message holds
        every static transform, as tf2's static broadcaster sends them: a latched topic keeps the last)."""
        self._static[child] = cv.transform_stamped(pose, parent, child, self._now_ns())
        self._publish_static()

    def _publish_static(self) -> None:
        transforms = list(self._static.values())
        if self._camera_transform is not None:
            transforms.append(self._camera_transform)
        self._tf_static.publish(TFMessage(transforms=transforms))

    def publish_joints(
        self, names: list[str], positions: np.ndarray, ns: int | None = None, *, velocities: np.ndarray | None = None
    ) -> None:
        ns = self._now_ns() if ns is None else int(ns)
        self._joints.publish(
            JointState(
                header=cv.make_header(ns, ""), name=list(names), position=[float(v) for v in positions],
                velocity=[] if velocities is None else [float(v) for v in velocities],
            )
        )

    def publish_frame_if_due(self) -> bool:
        """A camera frame when one is due at ``rate_hz`` (called from the sim's thread while the arm
        moves); whether one was published."""
        with self._lock:
            due = time.monotonic() - self._last_frame_wall >= 1.0 / self.rate_hz
        if due:
            self.publish_frame(self._frame())
        return due

    def publish_scene(self) -> None:
        """``cell/scene``: the scene's seed and size, and each object's centre now (the sim's ground
        truth, for benchmarks that judge a pick run from another process)."""
        objects = []
        for i, o in enumerate(self.world.objects):
            lo, hi = self.world.object_aabb(i)
            objects.append({"name": o.entry.name, "center": [round(float(v), 4) for v in (lo + hi) / 2.0],
                            "in_tray": self.world.tray.holds(lo, hi)})
        self._scene_revision += 1
        extra = {"objects": objects, "revision": self._scene_revision}
        self._scene.publish(String(data=json.dumps(self._scene_info | extra, sort_keys=True)))

    def publish_fixtures(self) -> None:
        """The cell's fixture boxes (at the arm's current joints) and named regions, latched."""
        boxes = self.world.fixture_boxes()
        regions = self.world.named_regions()
        self._fixtures.publish(cv.fixture_markers(boxes, regions, self._now_ns(), self.world.fixtures()))

    # ------------------------------------------------------------------ timers
    def _on_camera_timer(self) -> None:
        if self._picking:  # frames come from the executor's step reports meanwhile
            return
        try:
            self.publish_frame(self._frame())
        except RuntimeError as exc:  # the world closed under us (shutdown)
            self.node.get_logger().warning(f"camera: {exc}")

    def _on_joint_timer(self) -> None:
        if self._picking:
            return
        try:
            self.publish_joints(self.joint_names, self.world.joint_positions(), velocities=self.world.joint_velocities())
        except RuntimeError as exc:
            self.node.get_logger().warning(f"joint states: {exc}")

    # ------------------------------------------------------------------ during a pick
    def begin_pick(self) -> None:
        self._picking = True

    def end_pick(self) -> None:
        self._picking = False
        try:
            self.publish_fixtures()
            self.publish_scene()
        except RuntimeError as exc:
            self.node.get_logger().warning(f"fixtures: {exc}")

    def on_step(self, step: ExecutionStep) -> None:
        """The executor's step report (runs on the sim's thread): joint states, and a camera frame
        whenever one is due at ``rate_hz``."""
        self.publish_joints(step.joint_names, step.joint_positions)
        self.publish_frame_if_due()
