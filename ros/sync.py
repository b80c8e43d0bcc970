"""Frame assembly from ROS 2 topics and the latest-frame-wins slot that the nodes share.

:class:`FrameAssembler` pairs colour and depth images by stamp (exactly, or within ``slop_s``), takes the
latest camera info and the camera pose (``camera/pose`` PoseStamped, else a ``world`` -> image frame
transform from ``tf_static`` / ``tf``), and turns the set into an :class:`core.frames.RGBDFrame` through
:func:`ros.conversions.assemble_frame`. Pure Python over rclpy message objects: it creates no node.

:class:`LatestSlot` holds at most one pending item: a newer one replaces it and counts as a dropped frame.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from tf2_msgs.msg import TFMessage

from core.frames import RGBDFrame
from ros import conversions as cv
from ros.names import WORLD_FRAME

T = TypeVar("T")


def camera_qos(*, best_effort: bool = False) -> QoSProfile:
    """The camera subscriptions' QoS: reliable, keep last 2 by default. A camera image is fragmented over
    UDP, and with best effort one lost fragment loses the whole frame, so a best-effort reader of a
    full-size stream from another process misses most frames. A reliable reader does not match a
    best-effort publisher: ``best_effort=True`` for such cameras."""
    if best_effort:
        return qos_profile_sensor_data
    return QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE)


LATCHED_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""For latched topics (tf_static, cell/fixtures, cell/scene): a late subscriber gets the last message."""


@dataclass
class FrameSet:
    """A matched colour/depth pair and what came with it."""

    rgb: Image
    depth: Image
    info: CameraInfo | None
    cam_to_world: np.ndarray | None
    stamp_ns: int
    assembled_ns: int = 0
    """Wall clock (ns) when the pair completed here: stamp -> assembled is the transport's share of latency."""


class FrameAssembler:
    """Pairs images by stamp; thread-safe (subscription callbacks may run on several threads)."""

    def __init__(self, *, slop_s: float = 0.0, world_frame: str = WORLD_FRAME, pending: int = 8) -> None:
        self.slop_ns = round(max(0.0, slop_s) * 1e9)
        self.world_frame = world_frame
        self.pending = int(pending)
        self._lock = threading.Lock()
        self._rgb: OrderedDict[int, Image] = OrderedDict()
        self._depth: OrderedDict[int, Image] = OrderedDict()
        self.info: CameraInfo | None = None
        self._pose: tuple[int, np.ndarray] | None = None
        self._tf: dict[str, np.ndarray] = {}

    # ------------------------------------------------------------------ inputs
    def add_info(self, msg: CameraInfo) -> None:
        with self._lock:
            self.info = msg

    def add_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id and msg.header.frame_id != self.world_frame:
            return
        with self._lock:
            self._pose = (cv.stamp_ns(msg.header.stamp), cv.matrix_from_pose(msg.pose))

    def add_tf(self, msg: TFMessage) -> None:
        with self._lock:
            for t in msg.transforms:
                if t.header.frame_id == self.world_frame:
                    self._tf[str(t.child_frame_id)] = cv.matrix_from_transform(t.transform)

    def add_rgb(self, msg: Image) -> FrameSet | None:
        return self._add(msg, self._rgb, self._depth, rgb_first=True)

    def add_depth(self, msg: Image) -> FrameSet | None:
        return self._add(msg, self._depth, self._rgb, rgb_first=False)

    def _add(
        self, msg: Image, mine: OrderedDict[int, Image], other: OrderedDict[int, Image], *, rgb_first: bool
    ) -> FrameSet | None:
        ns = cv.stamp_ns(msg.header.stamp)
        with self._lock:
            match = self._match(ns, other)
            if match is None:
                mine[ns] = msg
                while len(mine) > self.pending:
                    mine.popitem(last=False)
                return None
            partner = other.pop(match)
            # pairs older than this one can never complete now
            for stamp in [s for s in other if s < match]:
                del other[stamp]
            for stamp in [s for s in mine if s < ns]:
                del mine[stamp]
            rgb, depth = (msg, partner) if rgb_first else (partner, msg)
            return FrameSet(
                rgb, depth, self.info, self._camera_pose(str(rgb.header.frame_id)), cv.stamp_ns(rgb.header.stamp),
                time.time_ns(),
            )

    def _match(self, ns: int, candidates: OrderedDict[int, Image]) -> int | None:
        if ns in candidates:
            return ns
        if self.slop_ns <= 0 or not candidates:
            return None
        best = min(candidates, key=lambda s: abs(s - ns))
        return best if abs(best - ns) <= self.slop_ns else None

    def _camera_pose(self, frame_id: str) -> np.ndarray | None:
        if self._pose is not None:
            return self._pose[1]
        return self._tf.get(frame_id)

    # ------------------------------------------------------------------ output
    @staticmethod
    def to_frame(frames: FrameSet) -> RGBDFrame:
        """The frame of a matched set; raises :class:`ros.conversions.FrameError` on bad input."""
        return cv.assemble_frame(frames.rgb, frames.depth, frames.info, frames.cam_to_world)


class LatestSlot(Generic[T]):
    """One pending item; ``put`` replaces an item nobody took yet (a dropped frame, counted)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: T | None = None
        self._closed = False
        self.received = 0
        self.dropped = 0

    def put(self, item: T) -> None:
        with self._cond:
            self.received += 1
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self._cond.notify_all()

    @property
    def pending(self) -> bool:
        """Whether an item waits to be taken."""
        with self._cond:
            return self._item is not None

    def take(self, timeout: float | None = None) -> T | None:
        """The pending item (waiting up to ``timeout``), or None on timeout or once closed."""
        with self._cond:
            if self._item is None and not self._closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
