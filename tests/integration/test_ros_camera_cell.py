"""``pick-console --camera ros``: the console session takes its frames from the ROS 2 camera topics
(``ros-sim`` in another process), the arm stays its own sim, and a pick still succeeds, judged from
physics on the object under the detection's mask."""

from __future__ import annotations

import argparse
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from ros.testing import RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow

SEED, OBJECTS = 3, 4


@pytest.fixture(scope="module")
def camera(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosProcess]:
    log = tmp_path_factory.mktemp("ros_camera") / "sim.log"
    args = ["ros-sim", "--seed", str(SEED), "--objects", str(OBJECTS), "--graspable-only", "--no-pick", "--rate", "10"]
    process = RosProcess(args, log)
    try:
        process.wait_for("ros-sim ready", 120)
        yield process
    finally:
        process.stop()


def _args(*argv: str) -> argparse.Namespace:
    from ros import cli as ros_cli

    parser = argparse.ArgumentParser()
    ros_cli.add_camera_option(parser)
    parser.add_argument("--objects", type=int, default=OBJECTS)
    parser.add_argument("--graspable-only", action="store_true")
    return parser.parse_args(list(argv))


def test_console_session_on_the_ros_camera_picks(camera: RosProcess, tmp_path: Path) -> None:
    from console.session import Session, SessionConfig
    from ros import cli as ros_cli
    from ros.camera_cell import RosCameraCell

    ros_env()
    factory = ros_cli.camera_cell_factory(_args("--camera", "ros", "--graspable-only"))
    assert factory is not None
    config = SessionConfig(seed=SEED, num_objects=OBJECTS, graspable_only=True, record_path=tmp_path / "s.rrd")
    session = Session(config, cell_factory=factory)
    try:
        cell = session.cell
        assert isinstance(cell, RosCameraCell)
        frame = session.frame
        assert frame is not None and frame.meta.get("source") == "ros" and frame.segmentation is None
        own = cell.delegate.capture()  # the same camera rendered by the console's own sim
        np.testing.assert_allclose(frame.cam_to_world, own.cam_to_world, atol=1e-6)
        assert np.mean(np.abs(frame.rgb.astype(int) - own.rgb.astype(int))) < 1.0

        result = session.detect("white cube")
        assert result.detections, "nothing detected on the ROS frame"
        session.select_detection(0)
        valid = [i for i, g in enumerate(session.grasps) if g.valid]
        assert valid
        session.select_grasp(valid[0])
        outcome = session.execute()
        assert outcome.success, outcome.reason
        assert outcome.target_label == "sim: white_cube_small"
        assert cell.frames_received > 0
    finally:
        session.close()


def test_capture_without_a_stream_says_what_to_start(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from ros.camera_cell import CameraStreamError, RosCameraCell
    from sim import SceneSpec, SimWorld

    env = ros_env()
    monkeypatch.setenv("ROS_DOMAIN_ID", str((int(env["ROS_DOMAIN_ID"]) + 17) % 200 + 1))  # an empty graph
    cell = RosCameraCell(SimWorld(SceneSpec(seed=SEED, num_objects=1)), timeout_s=1.5)
    try:
        with pytest.raises(CameraStreamError, match="ros-sim"):
            cell.capture()
    finally:
        cell.close()
