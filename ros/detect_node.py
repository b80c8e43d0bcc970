"""The open-vocabulary detector as a ROS 2 node (``pick-console ros-detect``).

Subscribes (reliable by default, see :func:`camera_qos`; ``best_effort`` for cameras that publish best
effort) to the colour image, the
registered depth image, the camera info and the camera pose (``camera/pose``, or ``tf_static`` / ``tf``
from ``world`` to the image frame), plus ``cell/fixtures`` (boxes to mask out, regions queries can name)
when a cell publishes them. The query comes from the ``query`` parameter or the ``detect/query``
std_msgs/String topic (the latest wins; ``;`` separates several queries, as in the console).

Publishes, with the header of the image the detections were found in (so 3D output is in the camera
frame): ``detect/detections`` vision_msgs/Detection2DArray (query as class id, calibrated score, pixel box),
``detect/detections_3d`` Detection3DArray (oriented box from the object's cloud), ``detect/objects``
sensor_msgs/PointCloud2 (the detected objects' points, field object_id), ``detect/markers``
visualization_msgs/MarkerArray, and once per ``stats_period_s`` ``detect/stats``
pick_console_interfaces/DetectorStats plus a log line (FPS, stamp -> publish latency, dropped frames).

Real time: the newest synchronised frame wins. Frames that arrive while one is being processed wait in a
one-frame slot; a newer one replaces them, and each replaced frame is counted as dropped. Bad input (no
camera info, sizes that differ, depth without valid pixels, no camera pose) and an empty or unparsable
query give a warning (at most one per reason every ``WARN_PERIOD_S``, with a count) and no output; the node
keeps running, and keeps its subscriptions through a peer's restart.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped
from pick_console_interfaces.msg import DetectorStats
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection2DArray, Detection3DArray
from visualization_msgs.msg import MarkerArray

from core.cell import Box, Fixture
from core.detection import DetectionResult
from core.frames import RGBDFrame
from perception import Detector, QueryError
from pipeline import PickPipeline
from ros import conversions as cv
from ros.names import (
    CAMERA_INFO_TOPIC,
    CAMERA_POSE_TOPIC,
    DEPTH_TOPIC,
    DETECTIONS_3D_TOPIC,
    DETECTIONS_TOPIC,
    FIXTURES_TOPIC,
    MARKERS_TOPIC,
    OBJECTS_TOPIC,
    QUERY_TOPIC,
    RGB_TOPIC,
    STATS_TOPIC,
    TF_STATIC_TOPIC,
    TF_TOPIC,
    WORLD_FRAME,
)
from ros.sync import LATCHED_QOS, FrameAssembler, FrameSet, LatestSlot, camera_qos

WARN_PERIOD_S = 5.0


class NoFrameError(RuntimeError):
    """The node's camera was asked for a frame before one was assembled from its subscriptions."""


class LatestFrameCamera:
    """The camera face of the detection node (:class:`core.cell.Camera`): the latest frame assembled
    from its image, depth, camera info and pose subscriptions. Thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._frame: RGBDFrame | None = None

    def put(self, frame: RGBDFrame) -> None:
        """The newest assembled frame (what the next :meth:`capture` returns)."""
        with self._lock:
            self._frame = frame

    def capture(self) -> RGBDFrame:
        """The latest assembled frame; :class:`NoFrameError` when none has arrived yet."""
        with self._lock:
            frame = self._frame
        if frame is None:
            raise NoFrameError(
                f"no camera frame has arrived yet: the detection node assembles its frames from {RGB_TOPIC}, "
                f"{DEPTH_TOPIC}, {CAMERA_INFO_TOPIC} and the camera pose ({CAMERA_POSE_TOPIC} or tf)"
            )
        return frame


class TopicFixtures:
    """A cell's layout (:class:`core.cell.CellLayout`) from ``cell/fixtures``: fixture boxes to mask
    out, regions queries can name, and the solid table and tray. The table's height is the top of the
    'table' solid; NaN while there is none (the detector then finds the table plane itself)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._boxes: tuple[Box, ...] = ()
        self._regions: dict[str, Box] = {}
        self._solids: tuple[Fixture, ...] = ()
        self.received = False
        self.updated = threading.Event()

    def update(self, msg: MarkerArray) -> None:
        boxes, regions = cv.boxes_from_fixture_markers(msg)
        solids = cv.solids_from_fixture_markers(msg)
        with self._lock:
            self._boxes, self._regions, self._solids, self.received = boxes, regions, solids, True
        self.updated.set()

    @property
    def table_height(self) -> float:
        with self._lock:
            tops = [f.hi[2] for f in self._solids if f.kind == "table"]
        return float(max(tops)) if tops else float("nan")

    def fixtures(self) -> tuple[Fixture, ...]:
        with self._lock:
            return self._solids

    def fixture_boxes(self) -> tuple[Box, ...]:
        with self._lock:
            return self._boxes

    def named_regions(self) -> dict[str, Box]:
        with self._lock:
            return dict(self._regions)


class TopicCell:
    """What the detection node grounds queries over: a camera and a layout, no arm. A detect-only
    cell of :class:`pipeline.PickPipeline` (planning or executing on it is refused by the pipeline),
    so the node detects exactly as the console does."""

    def __init__(self, camera: LatestFrameCamera, layout: TopicFixtures) -> None:
        self.camera = camera
        self.layout = layout

    def capture(self) -> RGBDFrame:
        return self.camera.capture()

    @property
    def table_height(self) -> float:
        return self.layout.table_height

    def fixtures(self) -> tuple[Fixture, ...]:
        return self.layout.fixtures()

    def fixture_boxes(self) -> tuple[Box, ...]:
        return self.layout.fixture_boxes()

    def named_regions(self) -> dict[str, Box]:
        return self.layout.named_regions()


@dataclass
class _Window:
    started: float
    processed: int = 0


class DetectNode:
    """The detection node's logic on a given rclpy ``node`` (the caller creates, spins and destroys it).

    query: the initial query (parameter ``query`` overrides it when set at launch). threshold: None keeps
    the detector's own. slop_s: colour/depth stamps may differ by this much (0: exact, as ros-sim stamps).
    """

    def __init__(
        self,
        node: Node,
        detector: Detector,
        *,
        query: str = "",
        threshold: float | None = None,
        stats_period_s: float = 1.0,
        slop_s: float = 0.0,
        world_frame: str = WORLD_FRAME,
        best_effort: bool = False,
    ) -> None:
        self.node = node
        self.detector = detector
        self.camera = LatestFrameCamera()
        self.layout = TopicFixtures()
        self.cell = TopicCell(self.camera, self.layout)
        self.pipeline = PickPipeline(self.cell, detector)
        self.assembler = FrameAssembler(slop_s=slop_s, world_frame=world_frame)
        self.slot: LatestSlot[FrameSet] = LatestSlot()
        self.log = node.get_logger()
        self._lock = threading.Lock()
        self._warned: dict[str, tuple[float, int]] = {}
        self.frames_processed = 0
        self.frames_published = 0
        self.frames_rejected = 0
        self.latencies_ms: deque[float] = deque(maxlen=1000)
        self.arrivals: deque[tuple[int, int]] = deque(maxlen=1000)
        """(stamp, assembled here) of every matched pair, in arrival order: the camera's cadence and the delivery's."""
        self.breakdown_ms: deque[tuple[float, float, float]] = deque(maxlen=1000)
        """(transport: stamp -> pair assembled, wait: assembled -> taken, process: taken -> published) per frame."""
        self._window_latencies: list[float] = []
        self._window = _Window(time.monotonic())
        self.last_stats: dict[str, float | int | str] = {}
        self._first_publish: float | None = None
        self._last_publish: float | None = None

        q = node.declare_parameter(
            "query", query, ParameterDescriptor(description="what to detect, e.g. 'the red cube' ('; ' separates several)")
        ).value
        t = node.declare_parameter(
            "threshold", -1.0 if threshold is None else float(threshold),
            ParameterDescriptor(description="calibrated score threshold in [0, 1]; negative keeps the model's"),
        ).value
        self.stats_period_s = float(
            node.declare_parameter("stats_period_s", float(stats_period_s), ParameterDescriptor(description="seconds between stats")).value
        )
        self.query = ""
        self._set_query(str(q or ""), source="parameter")
        self._set_threshold(float(t))
        node.add_on_set_parameters_callback(self._on_parameters)

        self.pub_2d = node.create_publisher(Detection2DArray, DETECTIONS_TOPIC, 10)
        self.pub_3d = node.create_publisher(Detection3DArray, DETECTIONS_3D_TOPIC, 10)
        self.pub_cloud = node.create_publisher(PointCloud2, OBJECTS_TOPIC, 2)
        self.pub_markers = node.create_publisher(MarkerArray, MARKERS_TOPIC, 2)
        self.pub_stats = node.create_publisher(DetectorStats, STATS_TOPIC, 10)

        sensor = camera_qos(best_effort=best_effort)
        node.create_subscription(Image, RGB_TOPIC, self._on_rgb, sensor)
        node.create_subscription(Image, DEPTH_TOPIC, self._on_depth, sensor)
        node.create_subscription(CameraInfo, CAMERA_INFO_TOPIC, self.assembler.add_info, sensor)
        node.create_subscription(PoseStamped, CAMERA_POSE_TOPIC, self.assembler.add_pose, sensor)
        node.create_subscription(TFMessage, TF_STATIC_TOPIC, self.assembler.add_tf, LATCHED_QOS)
        node.create_subscription(TFMessage, TF_TOPIC, self.assembler.add_tf, 10)
        node.create_subscription(MarkerArray, FIXTURES_TOPIC, self.layout.update, LATCHED_QOS)
        node.create_subscription(String, QUERY_TOPIC, self._on_query, 10)
        self._stats_timer = node.create_timer(self.stats_period_s, self._publish_stats)

        self._running = True
        self._worker = threading.Thread(target=self._work, name="detect-worker", daemon=True)
        self._worker.start()

    # ------------------------------------------------------------------ warnings
    def warn(self, reason: str, message: str) -> None:
        """Log a warning for ``reason`` at most once every WARN_PERIOD_S (with how often it happened)."""
        now = time.monotonic()
        with self._lock:
            last, count = self._warned.get(reason, (-1e9, 0))
            count += 1
            if now - last < WARN_PERIOD_S:
                self._warned[reason] = (last, count)
                return
            self._warned[reason] = (now, 0)
        suffix = f" ({count} times in the last {WARN_PERIOD_S:.0f} s)" if count > 1 else ""
        self.log.warning(message + suffix)

    # ------------------------------------------------------------------ inputs
    def _on_rgb(self, msg: Image) -> None:
        frames = self.assembler.add_rgb(msg)
        if frames is not None:
            self._arrived(frames)

    def _on_depth(self, msg: Image) -> None:
        frames = self.assembler.add_depth(msg)
        if frames is not None:
            self._arrived(frames)

    def _arrived(self, frames: FrameSet) -> None:
        with self._lock:
            self.arrivals.append((frames.stamp_ns, frames.assembled_ns))
        self.slot.put(frames)

    def _on_query(self, msg: String) -> None:
        self._set_query(str(msg.data), source=f"topic {QUERY_TOPIC}")

    def _set_query(self, text: str, *, source: str) -> bool:
        text = " ".join(text.split())
        if not text:
            with self._lock:
                self.query = ""
            self.log.warning(
                f"empty query from {source}: detection paused (set the 'query' parameter or publish on {QUERY_TOPIC})"
            )
            return True
        try:
            self.pipeline.parse_queries(text)
        except QueryError as exc:
            self.log.warning(f"query from {source} refused, keeping '{self.query}': {exc}")
            return False
        with self._lock:
            self.query = text
        self.log.info(f"query: '{text}' (from {source})")
        return True

    def _set_threshold(self, value: float) -> bool:
        if value < 0:
            return True
        if not np.isfinite(value) or value > 1.0:
            self.log.warning(f"threshold must be in [0, 1], got {value}; keeping {self.detector.threshold:.2f}")
            return False
        self.detector.threshold = float(value)
        return True

    def _on_parameters(self, params: list[Parameter]) -> SetParametersResult:
        for param in params:
            if param.name == "query" and not self._set_query(str(param.value or ""), source="parameter"):
                return SetParametersResult(successful=False, reason="query refused (see the log)")
            if param.name == "threshold" and not self._set_threshold(float(param.value)):
                return SetParametersResult(successful=False, reason="threshold must be in [0, 1]")
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ work
    def _work(self) -> None:
        while self._running:
            frames = self.slot.take(timeout=0.2)
            if frames is None:
                continue
            try:
                self.process(frames)
            except Exception as exc:  # a bug must not kill the node: say it and go on with the next frame
                self.warn("error", f"detection failed on a frame: {type(exc).__name__}: {exc}")

    def process(self, frames: FrameSet) -> DetectionResult | None:
        """Detect on one frame set and publish; None (and a warning) when the input or the query is bad."""
        taken_ns = time.time_ns()
        with self._lock:
            query = self.query
        if not query:
            self.frames_rejected += 1
            self.warn("query", f"no query set: not detecting (set the 'query' parameter or publish on {QUERY_TOPIC})")
            return None
        try:
            frame = self.assembler.to_frame(frames)
        except cv.FrameError as exc:
            self.frames_rejected += 1
            self.warn(_reason(str(exc)), f"frame {frames.stamp_ns / 1e9:.3f} refused: {exc}")
            return None
        self.camera.put(frame)
        try:
            result = self.pipeline.detect(frame, query)
        except QueryError as exc:
            self.frames_rejected += 1
            self.warn("query", f"query '{query}' refused: {exc}")
            return None
        self.frames_processed += 1
        self.publish(result, frames, frame)
        if frames.assembled_ns:
            done_ns = time.time_ns()
            self.breakdown_ms.append(
                ((frames.assembled_ns - frames.stamp_ns) / 1e6, (taken_ns - frames.assembled_ns) / 1e6, (done_ns - taken_ns) / 1e6)
            )
        return result

    def publish(self, result: DetectionResult, frames: FrameSet, frame: RGBDFrame) -> None:
        header = frames.rgb.header
        world_to_camera = np.linalg.inv(np.asarray(frame.cam_to_world, dtype=np.float64))
        arr2d, arr3d = cv.detection_arrays(result, header, world_to_camera)
        self.pub_2d.publish(arr2d)
        self.pub_3d.publish(arr3d)
        self.pub_cloud.publish(cv.objects_cloud(result, header, world_to_camera))
        self.pub_markers.publish(cv.detection_markers(result, header, world_to_camera))
        latency_ms = (self.node.get_clock().now().nanoseconds - frames.stamp_ns) / 1e6
        now = time.monotonic()
        with self._lock:
            if self._first_publish is None:
                self._first_publish = now
            self._last_publish = now
            self.frames_published += 1
            self.latencies_ms.append(latency_ms)
            self._window_latencies.append(latency_ms)
            self._window.processed += 1

    # ------------------------------------------------------------------ stats
    def stats(self) -> dict[str, float | int | str]:
        """FPS and latency over the window since the last call, and the counters since start."""
        now = time.monotonic()
        with self._lock:
            window, latencies = self._window, self._window_latencies
            self._window, self._window_latencies = _Window(now), []
            query = self.query
        elapsed = max(now - window.started, 1e-9)
        return {
            "fps": window.processed / elapsed,
            "latency_ms_median": float(np.median(latencies)) if latencies else float("nan"),
            "latency_ms_last": float(latencies[-1]) if latencies else float("nan"),
            "frames_received": self.slot.received,
            "frames_processed": self.frames_processed,
            "frames_dropped": self.slot.dropped,
            "frames_rejected": self.frames_rejected,
            "query": query,
        }

    def stats_summary(self) -> dict[str, float | int | str]:
        """Totals since the node started: sustained FPS (first to last publish), latency percentiles over
        the last 1000 frames, and the counters."""
        with self._lock:
            latencies = list(self.latencies_ms)
            first, last, published = self._first_publish, self._last_publish, self.frames_published
            query = self.query
        span = (last - first) if first is not None and last is not None else 0.0
        breakdown = np.array(list(self.breakdown_ms)).reshape(-1, 3)
        parts = {
            f"{name}_ms_median": float(np.median(breakdown[:, k])) if len(breakdown) else float("nan")
            for k, name in enumerate(("transport", "wait", "process"))
        }
        with self._lock:
            arrivals = np.array(list(self.arrivals), dtype=np.float64).reshape(-1, 2)
        for k, name in enumerate(("stamp", "arrival")):
            gaps = np.diff(arrivals[:, k]) / 1e6
            for q in (10, 50, 90):
                parts[f"{name}_interval_ms_p{q}"] = float(np.percentile(gaps, q)) if len(gaps) else float("nan")
        return {
            "fps_sustained": (published - 1) / span if published > 1 and span > 0 else float("nan"),
            "latency_ms_median": float(np.median(latencies)) if latencies else float("nan"),
            "latency_ms_p90": float(np.percentile(latencies, 90)) if latencies else float("nan"),
            **parts,
            "frames_received": self.slot.received,
            "frames_processed": self.frames_processed,
            "frames_published": published,
            "frames_dropped": self.slot.dropped,
            "frames_rejected": self.frames_rejected,
            "query": query,
        }

    def _publish_stats(self) -> None:
        stats = self.stats()
        self.last_stats = stats
        msg = DetectorStats(
            header=cv.make_header(int(self.node.get_clock().now().nanoseconds), ""),
            fps=float(stats["fps"]),
            latency_ms_median=float(stats["latency_ms_median"]),
            latency_ms_last=float(stats["latency_ms_last"]),
            frames_received=int(stats["frames_received"]),
            frames_processed=int(stats["frames_processed"]),
            frames_dropped=int(stats["frames_dropped"]),
            frames_rejected=int(stats["frames_rejected"]),
            query=str(stats["query"]),
        )
        self.pub_stats.publish(msg)
        if stats["frames_received"]:
            self.log.info(
                f"stats: {stats['fps']:.1f} FPS, latency median {stats['latency_ms_median']:.0f} ms "
                f"(last {stats['latency_ms_last']:.0f}), received {stats['frames_received']}, processed "
                f"{stats['frames_processed']}, dropped {stats['frames_dropped']}, rejected {stats['frames_rejected']} "
                f"| {json.dumps(stats['query'])}"
            )

    def close(self) -> None:
        self._running = False
        self.slot.close()
        self._worker.join(timeout=10.0)


def _reason(message: str) -> str:
    """A short key for a FrameError, so each kind of bad input is throttled on its own."""
    for key in ("sizes differ", "valid pixels", "camera pose", "encoding", "intrinsics", "camera info"):
        if key in message:
            return key
    return "frame"
