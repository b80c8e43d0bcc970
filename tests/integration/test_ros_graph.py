"""Done-when for the detector on ROS 2: ``ros-sim`` -> ``ros-detect`` -> a separate plain-rclpy subscriber
process receives vision_msgs/Detection2DArray whose box matches the sim's ground truth; the detection
node keeps working when the camera process restarts.

Three processes on a loopback graph (random ROS_DOMAIN_ID, discovery limited to localhost); every wait is
bounded and every process is stopped in the end.
"""

from __future__ import annotations

import json
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ros.testing import RosProcess, require_or_skip

require_or_skip()

pytestmark = pytest.mark.slow

SEED, OBJECTS = 3, 4  # graspable-only: red_mug_small, green_box_medium, white_cube_small, pink_teddy_bear_medium
QUERY, TARGET = "white cube", "white_cube_small"
SIM_ARGS = ["ros-sim", "--seed", str(SEED), "--objects", str(OBJECTS), "--graspable-only", "--no-pick", "--rate", "10"]

# A stock ROS 2 subscriber: rclpy and the vision_msgs types only, nothing of pick-console.
SUBSCRIBER = textwrap.dedent(
    """
    import json, sys, time
    import rclpy
    from vision_msgs.msg import Detection2DArray, Detection3DArray

    out_path, after_ns, timeout_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node("plain_subscriber")
    got = {"2d": [], "3d": []}

    def stamp(msg):
        return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec

    def on_2d(msg):
        if msg.detections and stamp(msg) > after_ns:
            got["2d"].append({
                "stamp": stamp(msg), "frame_id": msg.header.frame_id,
                "detections": [{
                    "class_id": d.results[0].hypothesis.class_id, "score": d.results[0].hypothesis.score,
                    "cx": d.bbox.center.position.x, "cy": d.bbox.center.position.y,
                    "w": d.bbox.size_x, "h": d.bbox.size_y, "id": d.id,
                } for d in msg.detections],
            })

    def on_3d(msg):
        if msg.detections and stamp(msg) > after_ns:
            d = msg.detections[0]
            c = d.bbox.center
            got["3d"].append({
                "stamp": stamp(msg), "frame_id": msg.header.frame_id,
                "position": [c.position.x, c.position.y, c.position.z],
                "orientation": [c.orientation.x, c.orientation.y, c.orientation.z, c.orientation.w],
                "size": [d.bbox.size.x, d.bbox.size.y, d.bbox.size.z],
            })

    node.create_subscription(Detection2DArray, "detect/detections", on_2d, 10)
    node.create_subscription(Detection3DArray, "detect/detections_3d", on_3d, 10)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and (len(got["2d"]) < 3 or not got["3d"]):
        rclpy.spin_once(node, timeout_sec=0.1)
    with open(out_path, "w") as f:
        json.dump(got, f)
    print("subscriber done", len(got["2d"]), len(got["3d"]), flush=True)
    node.destroy_node()
    rclpy.shutdown()
    """
)


@pytest.fixture(scope="module")
def ground_truth() -> dict[str, object]:
    from sim import SceneSpec, SimWorld

    world = SimWorld(SceneSpec(seed=SEED, num_objects=OBJECTS, graspable_only=True))
    try:
        frame = world.capture()
        index = next(o.object_id for o in world.objects if o.entry.name == TARGET)
        centre = world.object_center(index)
    finally:
        world.close()
    assert frame.segmentation is not None
    ys, xs = np.nonzero(frame.segmentation == index)
    return {"box": (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1), "centre": centre, "cam_to_world": frame.cam_to_world}


@pytest.fixture()
def graph(tmp_path: Path) -> Iterator[tuple[RosProcess, RosProcess, Path]]:
    sim = RosProcess(SIM_ARGS, tmp_path / "sim.log")
    detect = RosProcess(["ros-detect", "--query", QUERY, "--threads", "1"], tmp_path / "detect.log")
    try:
        sim.wait_for("ros-sim ready", 120)
        detect.wait_for("ros-detect ready", 180)
        yield sim, detect, tmp_path
    finally:
        detect.stop()
        sim.stop()


def _listen(tmp_path: Path, name: str, after_ns: int = 0, timeout_s: float = 90.0) -> dict[str, list[dict[str, object]]]:
    script = tmp_path / "plain_subscriber.py"
    script.write_text(SUBSCRIBER)
    out = tmp_path / f"{name}.json"
    with RosProcess([str(out), str(after_ns), str(timeout_s)], tmp_path / f"{name}.log", script=script) as sub:
        sub.wait(timeout_s + 60)
        assert sub.proc.returncode == 0, sub.tail()
    return json.loads(out.read_text())


def _iou(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def _check(got: dict[str, list[dict[str, object]]], truth: dict[str, object], detect: RosProcess) -> None:
    assert len(got["2d"]) >= 3, f"too few Detection2DArray messages: {got}\n{detect.tail()}"
    gt_box = truth["box"]
    for message in got["2d"]:
        assert message["frame_id"] == "camera_color_optical_frame"
        best = message["detections"][0]  # type: ignore[index]
        assert best["class_id"] == QUERY
        assert 0.0 < best["score"] <= 1.0
        box = (best["cx"] - best["w"] / 2, best["cy"] - best["h"] / 2, best["cx"] + best["w"] / 2, best["cy"] + best["h"] / 2)
        assert _iou(box, gt_box) > 0.8, (box, gt_box)  # type: ignore[arg-type]
    # the 3D box, in the image's (camera) frame, sits on the object's ground-truth centre
    message3d = got["3d"][0]
    assert message3d["frame_id"] == "camera_color_optical_frame"
    c2w = np.asarray(truth["cam_to_world"])
    centre_world = c2w[:3, :3] @ np.asarray(message3d["position"]) + c2w[:3, 3]
    assert np.linalg.norm(centre_world - np.asarray(truth["centre"])) < 0.03, (centre_world, truth["centre"])


def test_detections_reach_a_plain_subscriber_and_match_ground_truth(
    graph: tuple[RosProcess, RosProcess, Path], ground_truth: dict[str, object]
) -> None:
    sim, detect, tmp_path = graph
    _check(_listen(tmp_path, "first"), ground_truth, detect)

    # the camera process restarts: the detection node keeps its subscriptions and detects again
    sim.stop()
    restarted_ns = time.time_ns()
    sim2 = RosProcess(SIM_ARGS, tmp_path / "sim2.log")
    try:
        sim2.wait_for("ros-sim ready", 120)
        _check(_listen(tmp_path, "after_restart", after_ns=restarted_ns), ground_truth, detect)
        assert detect.proc.poll() is None, "the detection node died with its peer"
    finally:
        sim2.stop()
    assert "stats:" in detect.text() and "FPS" in detect.text()
