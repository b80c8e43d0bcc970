"""The detection node on a loopback graph, in one process: bad input is refused with a warning and no
output, the node keeps working, the newest frame wins and dropped frames are counted."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from ros.testing import require_or_skip, ros_env

require_or_skip()

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from pick_console_interfaces.msg import DetectorStats  # noqa: E402
from rclpy.context import Context  # noqa: E402
from rclpy.executors import MultiThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402
from std_msgs.msg import String  # noqa: E402
from vision_msgs.msg import Detection2DArray  # noqa: E402

from core.frames import RGBDFrame  # noqa: E402
from ros import conversions as cv  # noqa: E402
from ros import names  # noqa: E402

pytestmark = pytest.mark.slow

QUERY = "red cube"


def wait_until(predicate: Callable[[], bool], timeout_s: float = 30.0, what: str = "") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")


class LogRecorder:
    """Stands in for the node's logger and keeps the warnings."""

    def __init__(self, real: Any) -> None:
        self.real = real
        self.warnings: list[str] = []

    def warning(self, message: str, **kwargs: Any) -> None:
        self.warnings.append(message)
        self.real.warning(message)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.real, name)


class Graph:
    def __init__(self, frame: RGBDFrame) -> None:
        from perception import Detector, make_encoder
        from ros.detect_node import DetectNode

        ros_env()
        self.frame = frame
        self.context = Context()
        rclpy.init(context=self.context)
        self.detector = Detector(make_encoder("embedded"))
        self.node = rclpy.create_node("test_detect", context=self.context)
        self.logic = DetectNode(self.node, self.detector, query="", stats_period_s=0.5)
        self.log = LogRecorder(self.logic.log)
        self.logic.log = self.log  # type: ignore[assignment]
        self.camera = rclpy.create_node("test_camera", context=self.context)
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_rgb = self.camera.create_publisher(Image, names.RGB_TOPIC, qos)
        self.pub_depth = self.camera.create_publisher(Image, names.DEPTH_TOPIC, qos)
        self.pub_info = self.camera.create_publisher(CameraInfo, names.CAMERA_INFO_TOPIC, qos)
        self.pub_pose = self.camera.create_publisher(PoseStamped, names.CAMERA_POSE_TOPIC, qos)
        self.pub_query = self.camera.create_publisher(String, names.QUERY_TOPIC, 10)
        self.detections: list[Detection2DArray] = []
        self.stats: list[DetectorStats] = []
        self.camera.create_subscription(Detection2DArray, names.DETECTIONS_TOPIC, self.detections.append, 10)
        self.camera.create_subscription(DetectorStats, names.STATS_TOPIC, self.stats.append, 10)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.camera)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        wait_until(lambda: self.pub_rgb.get_subscription_count() > 0 and self.pub_query.get_subscription_count() > 0,
                   10, "discovery")
        self.stamp = 1_000_000_000

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:
                if self.context.ok():
                    raise

    def publish(self, *, info: bool = True, depth: np.ndarray | None = None, pose: bool = True) -> int:
        self.stamp += 100_000_000
        rgb_msg, depth_msg, info_msg = cv.frame_to_messages(self.frame, self.stamp, names.CAMERA_FRAME)
        if depth is not None:
            depth_msg = cv.depth_image(depth, depth_msg.header)
        if pose:
            self.pub_pose.publish(PoseStamped(header=cv.make_header(self.stamp, "world"), pose=cv.pose_msg(self.frame.cam_to_world)))
        if info:
            self.pub_info.publish(info_msg)
            # the info (latched by real drivers) must be in before the images: topics are not ordered,
            # and an earlier test's info (another size) must not meet this frame's images
            stamp = self.stamp
            wait_until(lambda: (info := self.logic.assembler.info) is not None and cv.stamp_ns(info.header.stamp) >= stamp,
                       10, "the camera info")
        time.sleep(0.05)
        self.pub_depth.publish(depth_msg)
        self.pub_rgb.publish(rgb_msg)
        return self.stamp

    def close(self) -> None:
        self.logic.close()
        self.context.try_shutdown()
        self.thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=1)
        self.detector.close()


@pytest.fixture(scope="module")
def graph() -> Iterator[Graph]:
    from tests.support.cells import crafted_world

    world = crafted_world()
    try:
        frame = world.capture()
    finally:
        world.close()
    g = Graph(frame)
    try:
        yield g
    finally:
        g.close()


def _rejected_after(graph: Graph, count: int) -> Callable[[], bool]:
    return lambda: graph.logic.frames_rejected >= count


def test_bad_input_warns_and_publishes_nothing(graph: Graph) -> None:
    logic = graph.logic
    # empty query (the node started with none): a good frame is not processed
    graph.publish()
    wait_until(_rejected_after(graph, 1), what="the frame without a query to be refused")
    assert any("no query set" in w for w in graph.log.warnings)
    graph.pub_query.publish(String(data="   "))
    wait_until(lambda: any("empty query from topic" in w for w in graph.log.warnings), 10, "the empty-query warning")
    graph.pub_query.publish(String(data=QUERY))
    wait_until(lambda: logic.query == QUERY, 10, "the query from the topic")

    logic.assembler.info = None  # as if no camera info ever came
    graph.publish(info=False)
    wait_until(_rejected_after(graph, 2), what="the frame without camera info")
    assert any("no camera info" in w for w in graph.log.warnings)

    wrong = np.ones((graph.frame.depth.shape[0] // 2, graph.frame.depth.shape[1] // 2), np.float32)
    graph.publish(depth=wrong)
    wait_until(_rejected_after(graph, 3), what="the frame with mismatched sizes")
    assert any("sizes differ" in w for w in graph.log.warnings)

    graph.publish(depth=np.full(graph.frame.depth.shape, np.nan, np.float32))
    wait_until(_rejected_after(graph, 4), what="the frame with NaN depth")
    assert any("valid pixels" in w for w in graph.log.warnings)

    time.sleep(0.5)
    assert graph.detections == [], "bad input must give no output"
    assert logic.frames_published == 0

    # and the node still works: a good frame gives the detection, with the image's header
    stamp = graph.publish()
    wait_until(lambda: len(graph.detections) >= 1, 60, "detections of a good frame")
    msg: Detection2DArray = graph.detections[-1]
    assert cv.stamp_ns(msg.header.stamp) == stamp
    assert msg.header.frame_id == names.CAMERA_FRAME
    assert msg.detections, "the red cube was not detected"
    best = next(iter(msg.detections))
    assert best.results[0].hypothesis.class_id == QUERY
    assert 0.0 < best.results[0].hypothesis.score <= 1.0
    # the box is the red cube's ground-truth box (sim segmentation)
    from sim import find_entries
    from tests.support.cells import crafted_entry_names

    names_ = crafted_entry_names()
    cube = next(i for i, n in enumerate(names_) if n in {e.name for e in find_entries(category="cube", color="red")})
    seg = graph.frame.segmentation
    assert seg is not None
    ys, xs = np.nonzero(seg == cube)
    gt = (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    box = best.bbox
    got = (box.center.position.x - box.size_x / 2, box.center.position.y - box.size_y / 2,
           box.center.position.x + box.size_x / 2, box.center.position.y + box.size_y / 2)
    assert _iou(got, gt) > 0.8, (got, gt)


def test_latest_frame_wins_and_drops_are_counted(graph: Graph) -> None:
    logic = graph.logic
    logic.query = QUERY
    release, entered = threading.Event(), threading.Event()
    original = logic.pipeline.detect

    def held(frame: RGBDFrame, text: str) -> Any:
        entered.set()
        release.wait(30)
        return original(frame, text)

    _settle(graph)  # frames from earlier tests must be through the node before we count
    logic.pipeline.detect = held  # type: ignore[method-assign]
    try:
        dropped0, published0 = logic.slot.dropped, logic.frames_published
        n0 = len(graph.detections)
        graph.publish()
        assert entered.wait(30), "the first frame never reached the detector"
        stamps = [graph.publish() for _ in range(4)]  # arrive while the first is processed
        wait_until(lambda: logic.slot.dropped - dropped0 >= 3,
                   20, "three frames to be replaced in the slot")
        release.set()
        wait_until(lambda: logic.frames_published - published0 >= 2, 60, "the held and the newest frame")
        time.sleep(0.5)
        assert logic.frames_published - published0 == 2
        assert logic.slot.dropped - dropped0 == 3
        assert cv.stamp_ns(graph.detections[-1].header.stamp) == stamps[-1], "the newest frame must win"
        assert len(graph.detections) - n0 == 2
    finally:
        release.set()
        logic.pipeline.detect = original  # type: ignore[method-assign]
    wait_until(lambda: any(s.frames_dropped >= 3 for s in graph.stats), 10, "a stats message counting the drops")
    last = graph.stats[-1]
    assert last.frames_processed >= 2 and last.query == QUERY  # at least the held frame and the newest
    summary = logic.stats_summary()
    assert int(summary["frames_dropped"]) >= 3 and float(summary["latency_ms_median"]) > 0
    # The latency's breakdown accounts for it: transport + wait in the slot + processing, per frame
    # (the held frame's processing holds the newest one in the slot).
    for (transport, wait, process), latency in zip(list(logic.breakdown_ms)[-2:], list(logic.latencies_ms)[-2:], strict=True):
        assert transport >= 0 and wait >= 0 and process > 0
        assert abs(transport + wait + process - latency) < 20.0, (transport, wait, process, latency)
    held_wait = list(logic.breakdown_ms)[-1][1]
    assert held_wait > 10.0, "the newest frame waited in the slot while the held one was processed"
    assert {"transport_ms_median", "wait_ms_median", "process_ms_median"} <= set(summary)


def _settle(graph: Graph, quiet_s: float = 1.0) -> None:
    """Wait until the node has nothing pending and has published nothing new for ``quiet_s``."""
    logic = graph.logic
    deadline = time.monotonic() + 30.0
    last, since = (logic.frames_published, logic.frames_rejected), time.monotonic()
    while time.monotonic() < deadline:
        now = (logic.frames_published, logic.frames_rejected)
        if now != last or logic.slot.pending:
            last, since = now, time.monotonic()
        elif time.monotonic() - since >= quiet_s:
            return
        time.sleep(0.05)
    raise AssertionError("the detection node never went quiet")


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0
