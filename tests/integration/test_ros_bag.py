"""Done-when for bags: a recorded console session exported as a ROS 2 bag in MCAP storage reads back
every topic, with the recorded values (rosbags only: no rclpy needed)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from ros.testing import require_or_skip

require_or_skip(rosbags_only=True)

from ros.bag_export import TOPICS, BagExportError, export_bag, read_bag  # noqa: E402

if TYPE_CHECKING:
    from console.session import Session

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray, str]:
    """A session: one Detect, one Execute (joint states), closed so the file has its footer."""
    from console.session import Session, SessionConfig
    from tests.support.cells import crafted_world

    path = tmp_path_factory.mktemp("bag") / "session.rrd"
    session: Session = Session(SessionConfig(record_path=path), cell=crafted_world())
    try:
        first_rgb = session.frame.rgb.copy() if session.frame is not None else np.zeros(0)
        session.detect("red cube")
        session.select_detection(0)
        session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
        outcome = session.execute()
        assert outcome.success, outcome.reason
    finally:
        session.close()
    return path, first_rgb, "red cube"


def test_bag_round_trip_reads_back_every_topic(recorded: tuple[Path, np.ndarray, str], tmp_path: Path) -> None:
    rrd, first_rgb, query = recorded
    bag = tmp_path / "session_bag"
    counts = export_bag(rrd, bag)
    assert set(counts) == set(TOPICS), f"missing topics: {set(TOPICS) - set(counts)}"
    assert (bag / "metadata.yaml").is_file() and list(bag.glob("*.mcap")), "not an MCAP bag"
    assert "storage_identifier: mcap" in (bag / "metadata.yaml").read_text()

    messages = read_bag(bag)
    assert {topic: len(v) for topic, v in messages.items()} == counts
    for topic, entries in messages.items():
        assert entries, topic
        stamps = [ns for ns, _ in entries]
        assert stamps == sorted(stamps), f"{topic} is not in time order"

    image = messages["/camera/color/image_raw"][0][1]
    assert (image.encoding, image.width, image.height) == ("rgb8", 640, 480)
    np.testing.assert_array_equal(np.asarray(image.data).reshape(480, 640, 3), first_rgb)
    depth = messages["/camera/aligned_depth_to_color/image_raw"][0][1]
    assert depth.encoding == "32FC1"
    values = np.frombuffer(np.asarray(depth.data).tobytes(), "<f4")
    assert np.nanmin(values) > 0.1 and np.isnan(values).any()
    info = messages["/camera/color/camera_info"][0][1]
    assert info.k[0] > 100 and info.k[2] == pytest.approx(319.5)
    tf = messages["/tf"][0][1].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ("world", "camera_color_optical_frame")

    detections = messages["/detect/detections"][0][1]
    best = detections.detections[0]
    assert best.results[0].hypothesis.class_id == query
    assert 0.0 < best.results[0].hypothesis.score <= 1.0
    assert best.bbox.size_x > 5 and best.bbox.size_y > 5
    boxes3d = messages["/detect/detections_3d"][0][1]
    assert any(d.results[0].hypothesis.class_id == query for d in boxes3d.detections)
    assert messages["/scene/points"][0][1].width > 1000
    assert messages["/detect/objects"][0][1].width > 100

    joints = [m for _, m in messages["/joint_states"]]
    assert len(joints) > 20 and "panda_joint1" in joints[0].name
    first, last = np.asarray(joints[0].position), np.asarray(joints[len(joints) // 2].position)
    assert np.abs(first - last).max() > 0.05, "the joint states do not show the arm moving"
    assert any("outcome" in m.data for _, m in messages["/session/events"])
    assert '"success": true' in messages["/session/outcome"][0][1].data
    assert messages["/session/query"][0][1].data == query


def test_export_refuses_to_overwrite_and_reports_bad_files(recorded: tuple[Path, np.ndarray, str], tmp_path: Path) -> None:
    from recordings import RecordingError

    rrd = recorded[0]
    bag = tmp_path / "b"
    export_bag(rrd, bag)
    with pytest.raises(BagExportError, match="exists"):
        export_bag(rrd, bag)
    export_bag(rrd, bag, overwrite=True)
    with pytest.raises(RecordingError, match="not found"):
        export_bag(tmp_path / "missing.rrd", tmp_path / "c")
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording at all")
    with pytest.raises(RecordingError):
        export_bag(junk, tmp_path / "d")


def test_export_command(recorded: tuple[Path, np.ndarray, str], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ros import cli as ros_cli

    assert ros_cli.main(["export", str(recorded[0]), "--bag", str(tmp_path / "cli_bag")]) == 0
    assert "/camera/color/image_raw" in capsys.readouterr().out
    assert ros_cli.main(["export", str(tmp_path / "nope.rrd"), "--bag", str(tmp_path / "x")]) == 2
