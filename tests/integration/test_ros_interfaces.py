"""The generated interfaces are the real ones, and messages <-> project types round-trip.

The type hashes (RIHS01) below were computed by rosidl from upstream vision_msgs 4.1.1's own
definitions (ros-perception/vision_msgs, branch ros2): equal hashes mean a stock vision_msgs subscriber
in another process matches our publishers.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from ros.testing import require_or_skip

require_or_skip()

from core.frames import CameraIntrinsics, RGBDFrame  # noqa: E402
from ros import conversions as cv  # noqa: E402
from ros.sync import FrameAssembler, LatestSlot  # noqa: E402

UPSTREAM_VISION_MSGS_4_1_1 = {
    "Point2D": "RIHS01_eab0e83f44ab4de92ceaf76dd7d0e7638f2bdd1d16ffbe16c7a136c48e407247",
    "Pose2D": "RIHS01_b0b5d1d7b4c20dd4fcde3ed1d4b289a919290572007d67a97043814db25d3648",
    "BoundingBox2D": "RIHS01_008eacbb0cf8f26e83795547bed013eec3675485ef386ec056d80eaaf1c1ce2f",
    "BoundingBox3D": "RIHS01_bbb73a65c163d7f9bb29009c7bde9f7faa576bd2d23299c4511d19230dab4698",
    "ObjectHypothesis": "RIHS01_51da43cec11c01957a64d1e05a24acd18aae7745ec30b74348ad5f6d634f7f90",
    "ObjectHypothesisWithPose": "RIHS01_41c12344c0396c48b81df12467c192d99b2a0eb1463c5c37194e4223251c80bc",
    "Detection2D": "RIHS01_0d12b69df5c593b3455b7346fac8205437a7d4bcb09b9e0e0b2dde787ded38ea",
    "Detection2DArray": "RIHS01_214274120007f4a683866481336b70310268cfa107aebe9d594a6acf75bda968",
    "Detection3D": "RIHS01_ddd703be132ab0b69d33121f1bb034132bfbb3b0ac5f9fb1516005ba1c8a265b",
    "Detection3DArray": "RIHS01_793f5eab9595ac1c0da07873cc859db42eae51f0ee76056db8562515d830e018",
}


def _installed_hash(package: str, name: str) -> str:
    # the build script installs into the venv's prefix (share/<package>/msg/<Name>.json)
    share = Path(sys.prefix) / "share" / package
    description = json.loads((share / "msg" / f"{name}.json").read_text())
    return description["type_hashes"][0]["hash_string"]


@pytest.mark.parametrize("name", sorted(UPSTREAM_VISION_MSGS_4_1_1))
def test_vision_msgs_type_hashes_equal_upstream(name: str) -> None:
    assert _installed_hash("vision_msgs", name) == UPSTREAM_VISION_MSGS_4_1_1[name]


def test_bag_typestore_hashes_equal_the_generated_ones() -> None:
    from ros.bag_export import typestore

    store = typestore()
    for name, expected in UPSTREAM_VISION_MSGS_4_1_1.items():
        assert store.hash_rihs01(f"vision_msgs/msg/{name}") == expected
    # tf2_msgs/TFMessage: our definition hashes like the kilted store's (upstream geometry2)
    assert _installed_hash("tf2_msgs", "TFMessage") == store.hash_rihs01("tf2_msgs/msg/TFMessage")


def test_message_layouts() -> None:
    from pick_console_interfaces.action import Pick
    from vision_msgs.msg import Detection2D, Detection3D, ObjectHypothesisWithPose

    assert Detection2D.get_fields_and_field_types() == {
        "header": "std_msgs/Header",
        "results": "sequence<vision_msgs/ObjectHypothesisWithPose>",
        "bbox": "vision_msgs/BoundingBox2D",
        "id": "string",
    }
    assert Detection3D.get_fields_and_field_types()["bbox"] == "vision_msgs/BoundingBox3D"
    assert ObjectHypothesisWithPose.get_fields_and_field_types() == {
        "hypothesis": "vision_msgs/ObjectHypothesis",
        "pose": "geometry_msgs/PoseWithCovariance",
    }
    assert set(Pick.Goal.get_fields_and_field_types()) == {"query", "use_grasp_override", "grasp_pose"}
    assert {"success", "failed_phase", "failure", "reason"} <= set(Pick.Result.get_fields_and_field_types())
    assert set(Pick.Feedback.get_fields_and_field_types()) == {"phase", "phase_index", "phase_count", "sim_time_s"}


def _frame(w: int = 64, h: int = 48) -> RGBDFrame:
    rng = np.random.default_rng(0)
    depth = rng.uniform(0.5, 1.5, (h, w)).astype(np.float32)
    depth[:3, :5] = np.nan
    pose = np.eye(4)
    pose[:3, 3] = [0.9, 0.1, 0.8]
    return RGBDFrame(
        rgb=rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
        depth=depth,
        intrinsics=CameraIntrinsics(w, h, 50.0, 51.0, w / 2 - 0.5, h / 2 - 0.5),
        cam_to_world=pose,
    )


def test_frame_round_trip() -> None:
    frame = _frame()
    rgb, depth, info = cv.frame_to_messages(frame, 1_234_567_890_123, "cam")
    out = cv.assemble_frame(rgb, depth, info, frame.cam_to_world)
    np.testing.assert_array_equal(out.rgb, frame.rgb)
    np.testing.assert_array_equal(np.isnan(out.depth), np.isnan(frame.depth))
    np.testing.assert_allclose(out.depth[~np.isnan(out.depth)], frame.depth[~np.isnan(frame.depth)])
    assert out.intrinsics == frame.intrinsics
    assert out.timestamp_s == pytest.approx(1234.567890123)
    assert cv.stamp_ns(rgb.header.stamp) == 1_234_567_890_123


def test_other_encodings_decode() -> None:
    frame = _frame()
    header = cv.make_header(5, "cam")
    bgr = cv.rgb_image(frame.rgb[:, :, ::-1], header)
    bgr.encoding = "bgr8"
    np.testing.assert_array_equal(cv.decode_rgb(bgr), frame.rgb)
    mm = np.nan_to_num(frame.depth * 1000.0).astype("<u2")
    depth16 = cv.depth_image(frame.depth, header)
    depth16.encoding, depth16.step, depth16.data = "16UC1", frame.depth.shape[1] * 2, mm.tobytes()
    decoded = cv.decode_depth(depth16)
    assert np.isnan(decoded[0, 0])
    np.testing.assert_allclose(decoded[10, 10], frame.depth[10, 10], atol=1e-3)
    odd = cv.rgb_image(frame.rgb, header)
    odd.encoding = "yuv422"
    with pytest.raises(cv.FrameError, match="unsupported colour encoding"):
        cv.decode_rgb(odd)


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("no camera info", "no camera info"),
        ("mismatched sizes", "sizes differ"),
        ("NaN depth", "valid pixels"),
        ("no pose", "no camera pose"),
        ("uncalibrated", "no valid intrinsics"),
        ("short data", "image data holds"),
    ],
)
def test_bad_frames_raise_frame_error(case: str, match: str) -> None:
    frame = _frame()
    rgb, depth, info = cv.frame_to_messages(frame, 7, "cam")
    pose: np.ndarray | None = frame.cam_to_world
    info_msg = info
    if case == "no camera info":
        info_msg = None
    elif case == "mismatched sizes":
        depth = cv.depth_image(np.ones((24, 32), np.float32), depth.header)
    elif case == "NaN depth":
        depth = cv.depth_image(np.full(frame.depth.shape, np.nan, np.float32), depth.header)
    elif case == "no pose":
        pose = None
    elif case == "uncalibrated":
        info.k = [0.0] * 9
    elif case == "short data":
        rgb.data = rgb.data[:100]
    with pytest.raises(cv.FrameError, match=match):
        cv.assemble_frame(rgb, depth, info_msg, pose)


def test_assembler_pairs_by_stamp_and_takes_the_latest_info_and_pose() -> None:
    from geometry_msgs.msg import PoseStamped

    frame = _frame()
    assembler = FrameAssembler()
    rgb1, depth1, info = cv.frame_to_messages(frame, 100, "cam")
    rgb2, depth2, _ = cv.frame_to_messages(frame, 200, "cam")
    assembler.add_info(info)
    assembler.add_pose(PoseStamped(header=cv.make_header(100, "world"), pose=cv.pose_msg(frame.cam_to_world)))
    assert assembler.add_rgb(rgb1) is None
    assert assembler.add_rgb(rgb2) is None
    matched = assembler.add_depth(depth2)  # the newer pair completes first...
    assert matched is not None and matched.stamp_ns == 200
    assert assembler.add_depth(depth1) is None  # ...and the older rgb was dropped with it
    out = FrameAssembler.to_frame(matched)
    np.testing.assert_allclose(out.cam_to_world, frame.cam_to_world, atol=1e-9)


def test_latest_slot_counts_dropped_frames() -> None:
    slot: LatestSlot[int] = LatestSlot()
    for i in range(5):
        slot.put(i)
    assert slot.take(timeout=0.1) == 4
    assert (slot.received, slot.dropped) == (5, 4)
    assert slot.take(timeout=0.01) is None
    slot.close()
    assert slot.take(timeout=5.0) is None  # returns at once once closed


def test_pointcloud_round_trip() -> None:
    header = cv.make_header(1, "world")
    points = np.array([[0.1, 0.2, 0.3], [1.0, -1.0, 0.5]])
    colors = np.array([[255, 0, 10], [1, 2, 3]], np.uint8)
    msg = cv.pointcloud2(points, colors, header, object_ids=[3, 4])
    out_points, out_colors, ids = cv.read_pointcloud2(msg)
    np.testing.assert_allclose(out_points, points, atol=1e-6)
    np.testing.assert_array_equal(out_colors, colors)
    assert ids.tolist() == [3, 4]


def test_the_detection_nodes_camera_gives_the_latest_frame_or_says_none_came() -> None:
    from pipeline import PickPipeline
    from ros.detect_node import LatestFrameCamera, NoFrameError, TopicCell, TopicFixtures

    camera, layout = LatestFrameCamera(), TopicFixtures()
    cell = TopicCell(camera, layout)
    with pytest.raises(NoFrameError, match="no camera frame has arrived yet"):
        cell.capture()
    k = CameraIntrinsics(width=4, height=3, fx=2.0, fy=2.0, cx=2.0, cy=1.5)
    frames = [RGBDFrame(rgb=np.full((3, 4, 3), i, np.uint8), depth=np.ones((3, 4), np.float32), intrinsics=k,
                        cam_to_world=np.eye(4)) for i in (1, 2)]
    for frame in frames:
        camera.put(frame)
    assert cell.capture() is frames[-1]
    # The layout: regions and masks from cell/fixtures; no table height, no solid fixtures.
    assert np.isnan(cell.table_height) and cell.fixtures() == () and cell.fixture_boxes() == ()
    regions = {"tray": ((0.1, 0.2, 0.0), (0.3, 0.4, 0.1))}
    layout.update(cv.fixture_markers((((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),), regions, 1))
    assert layout.received and set(cell.named_regions()) == {"tray"} and len(cell.fixture_boxes()) == 1
    # A pipeline over it detects only: planning asks for an arm it does not have.
    pipeline = PickPipeline(cell)
    with pytest.raises(RuntimeError, match="no arm"):
        _ = pipeline.arm_cell


def test_fixture_markers_round_trip() -> None:
    boxes = (((0.0, 0.0, 0.0), (1.0, 2.0, 3.0)),)
    regions = {"tray": ((0.1, 0.2, 0.0), (0.3, 0.4, 0.1))}
    out_boxes, out_regions = cv.boxes_from_fixture_markers(cv.fixture_markers(boxes, regions, 1))
    np.testing.assert_allclose(np.array(out_boxes), np.array(boxes), atol=1e-9)
    np.testing.assert_allclose(np.array(out_regions["tray"]), np.array(regions["tray"]), atol=1e-9)


def test_the_ros_cells_are_work_cells() -> None:
    from core.cell import Camera, CellLayout, PickingArm, SensingCell, WorkCell
    from ros.camera_cell import RosCameraCell
    from ros.detect_node import LatestFrameCamera, TopicCell, TopicFixtures

    camera, layout = LatestFrameCamera(), TopicFixtures()
    cell = TopicCell(camera, layout)
    # The detection node's cell is a camera and a layout, and no arm at all.
    assert isinstance(camera, Camera) and isinstance(layout, CellLayout)
    assert isinstance(cell, SensingCell)
    assert not isinstance(cell, PickingArm) and not isinstance(cell, WorkCell)
    for name in ("capture", "fixture_boxes", "named_regions", "reachability_check", "place_position",
                 "joint_names", "joint_positions", "robot_description", "execute", "close", "table_height"):
        assert hasattr(RosCameraCell, name), name
