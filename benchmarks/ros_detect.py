"""Detection node throughput on a live ROS 2 stream: FPS sustained on a 15 Hz camera,
median image-stamp -> published-detections latency, dropped frames, with the machine's load.

Runs ``pick-console ros-sim`` (the camera, at ``--rate``) and ``pick-console ros-detect`` as processes on
a private loopback graph (random ROS_DOMAIN_ID, localhost discovery), listens to ``detect/detections``
and ``detect/stats`` here, and after ``--warmup`` seconds measures for ``--seconds``::

    .venv/bin/python -m benchmarks.ros_detect --seconds 30 --json benchmarks/results/ros-detect.json

Reported: ``fps_sustained`` (detection messages received in the window / window), ``latency_ms_median``
and ``p90`` (the node's own stamp -> publish figure, from its stats totals) and ``receive_latency_ms_median``
(stamp -> received here: publish plus delivery), frames published by the camera, received, processed
and dropped by the node (latest frame wins) in the window, frames the node never received (published -
received: replaced in the keep-last history before its executor took them), the pipeline's own detect
time on the same scene without ROS (``baseline_pipeline_detect_ms_median``, measured just before), and
the load average before and after (these machines are shared: read the numbers with the load).
By default the sim renders only when its scene moved (a static scene re-publishes the last render with a
new stamp, as a camera elsewhere would cost this machine nothing); ``--always-render`` renders every
frame here too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._report import write_report
from perception.models.registry import DEFAULT_SPEC


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def run(args: argparse.Namespace) -> dict[str, Any]:
    from ros import require_ros
    from ros.testing import RosProcess, ros_env

    require_ros()
    ros_env()
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from pick_console_interfaces.msg import DetectorStats
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from vision_msgs.msg import Detection2DArray

    from ros import conversions as cv

    load_before = _load()
    baseline = _baseline(args) if args.baseline_frames > 0 else None
    work = Path(tempfile.mkdtemp(prefix="ros-detect-bench-"))
    sim_args = ["ros-sim", "--seed", str(args.seed), "--objects", str(args.objects), "--no-pick", "--rate", str(args.rate)]
    if args.always_render:
        sim_args.append("--always-render")
    detect_args = ["ros-detect", "--query", args.query, "--model", args.model, "--stats-json", str(work / "totals.json")]
    if args.threads:
        detect_args += ["--threads", str(args.threads)]
    sim = RosProcess(sim_args, work / "sim.log")
    detect = RosProcess(detect_args, work / "detect.log")
    received: list[tuple[float, int, int]] = []  # (receive wall s, stamp ns, detections)
    captures: list[float] = []  # receive wall s of each camera/pose (one per published capture)
    stats: list[DetectorStats] = []
    context = Context()
    try:
        sim.wait_for("ros-sim ready", 180)
        detect.wait_for("ros-detect ready", 240)
        rclpy.init(context=context)
        node = rclpy.create_node("ros_detect_benchmark", context=context)

        def on_detections(msg: Detection2DArray) -> None:
            received.append((time.time(), cv.stamp_ns(msg.header.stamp), len(msg.detections)))

        node.create_subscription(Detection2DArray, "detect/detections", on_detections, QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(DetectorStats, "detect/stats", stats.append, 10)
        node.create_subscription(PoseStamped, "camera/pose", lambda _: captures.append(time.time()), 50)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)

        def spin(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)

        spin(args.warmup)
        start_stats = stats[-1] if stats else None
        window_start = time.time()
        spin(args.seconds)
        window_end = time.time()
        end_stats = stats[-1] if stats else None
        load_after = _load()
    finally:
        context.try_shutdown()
        detect.stop(timeout_s=30)
        sim.stop(timeout_s=30)
    totals: dict[str, Any] = {}
    if (work / "totals.json").exists():
        totals = json.loads((work / "totals.json").read_text())
    in_window = [r for r in received if window_start <= r[0] <= window_end]
    receive_latency = [(t * 1e9 - stamp) / 1e6 for t, stamp, _ in in_window]
    published = _frames_published(sim.text())
    window: dict[str, Any] = {"camera_frames_published": sum(1 for t in captures if window_start <= t <= window_end)}
    if start_stats is not None and end_stats is not None:
        window |= {
            "frames_received": int(end_stats.frames_received - start_stats.frames_received),
            "frames_processed": int(end_stats.frames_processed - start_stats.frames_processed),
            "frames_dropped": int(end_stats.frames_dropped - start_stats.frames_dropped),
            "frames_rejected": int(end_stats.frames_rejected - start_stats.frames_rejected),
        }
        # frames the node never saw: replaced in the reliable keep-last-2 history before it took them
        window["frames_not_received"] = window["camera_frames_published"] - window["frames_received"]
    return {
        "benchmark": "ros_detect",
        "settings": {
            "rate_hz": args.rate, "seconds": args.seconds, "warmup_s": args.warmup, "seed": args.seed,
            "objects": args.objects, "query": args.query, "model": args.model, "threads": args.threads,
            "always_render": args.always_render, "resolution": "640x480",
        },
        "fps_sustained": len(in_window) / max(window_end - window_start, 1e-9),
        "latency_ms_median": totals.get("latency_ms_median"),
        "latency_ms_p90": totals.get("latency_ms_p90"),
        "receive_latency_ms_median": statistics.median(receive_latency) if receive_latency else None,
        "frames_with_a_detection": sum(1 for r in in_window if r[2] > 0),
        "window": window,
        "baseline_pipeline_detect_ms_median": baseline,
        "camera_frames_published_total": published,
        "node_totals": totals,
        "load_average_before": load_before,
        "load_average_after": load_after,
        "cpu_count": os.cpu_count(),
    }


def _baseline(args: argparse.Namespace) -> float:
    """Median ms of the pick pipeline's detect on one rendered frame of the same scene, in this process
    with the same torch threads, right before the graph starts: what the node's per-frame cost would be
    without ROS, under the load of the moment."""
    import torch

    from perception import Detector, make_encoder
    from pipeline import PickPipeline
    from sim import SceneSpec, SimWorld

    if args.threads:
        torch.set_num_threads(args.threads)
    world = SimWorld(SceneSpec(seed=args.seed, num_objects=args.objects))
    detector = Detector(make_encoder(args.model))
    try:
        pipeline = PickPipeline(world, detector)
        frame = world.capture()
        pipeline.detect(frame, args.query)  # warm-up
        times = []
        for _ in range(args.baseline_frames):
            started = time.perf_counter()
            pipeline.detect(frame, args.query)
            times.append((time.perf_counter() - started) * 1000.0)
    finally:
        detector.close()
        world.close()
    return statistics.median(times)


def _frames_published(log: str) -> int | None:
    for line in reversed(log.splitlines()):
        if "frames published" in line:
            try:
                return int(line.split("ros-sim: ")[1].split(" frames published")[0])
            except (IndexError, ValueError):
                return None
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="measurement window (default 30)")
    parser.add_argument("--warmup", type=float, default=10.0, help="seconds after both nodes are ready before measuring (default 10)")
    parser.add_argument("--rate", type=float, default=15.0, help="camera rate, Hz (default 15)")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--objects", type=int, default=6)
    parser.add_argument("--query", default="red mug")
    parser.add_argument("--model", default=DEFAULT_SPEC, help=f"detector backend (default {DEFAULT_SPEC!r})")
    parser.add_argument("--threads", type=int, default=1, help="torch threads in the detection node (default 1)")
    parser.add_argument("--baseline-frames", type=int, default=10, help="frames timed without ROS first (0: skip)")
    parser.add_argument("--always-render", action="store_true", help="the sim renders every frame")
    parser.add_argument("--json", type=Path, default=None, help="also write the report here")
    args = parser.parse_args(argv)
    write_report(run(args), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
