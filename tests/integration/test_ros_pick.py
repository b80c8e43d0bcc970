"""Done-when for the pick action: a Pick goal succeeds with feedback for every phase; a cancelled one
stops the arm. ``ros-sim`` (which serves the action on its sim) and ``ros-pick`` (a client) are separate
processes on a loopback graph."""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from core.grasp import PICK_PHASES
from ros.testing import RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow

SIM_ARGS = ["ros-sim", "--seed", "3", "--objects", "4", "--graspable-only", "--threads", "1"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RosProcess]:
    log = tmp_path_factory.mktemp("ros_pick") / "sim.log"
    process = RosProcess(SIM_ARGS, log)
    try:
        process.wait_for("ros-sim ready", 180)
        yield process
    finally:
        process.stop()


def _pick(tmp_path: Path, name: str, *args: str) -> tuple[int, dict[str, Any], str]:
    with RosProcess(["ros-pick", *args, "--timeout", "240"], tmp_path / f"{name}.log") as client:
        code = client.wait(300)
        text = client.text()
    result_line = [line for line in text.splitlines() if line.startswith("{")]
    assert result_line, text
    return code, json.loads(result_line[-1]), text


def _joint_samples(seconds: float) -> list[list[float]]:
    import rclpy
    from rclpy.context import Context
    from sensor_msgs.msg import JointState

    ros_env()
    context = Context()
    rclpy.init(context=context)
    samples: list[list[float]] = []
    try:
        node = rclpy.create_node("joint_listener", context=context)
        node.create_subscription(JointState, "joint_states", lambda m: samples.append(list(m.position)), 10)
        from rclpy.executors import SingleThreadedExecutor

        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        first_by = time.monotonic() + 15.0  # discovery first, then the sampling window
        while not samples and time.monotonic() < first_by:
            executor.spin_once(timeout_sec=0.05)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
    finally:
        context.try_shutdown()
    return samples


def test_pick_goal_succeeds_with_feedback_for_every_phase(sim: RosProcess, tmp_path: Path) -> None:
    code, result, text = _pick(tmp_path, "white_cube", "white cube")
    assert code == 0, text
    assert result["status"] == "succeeded"
    assert result["success"] and result["grasped"] and result["in_tray"]
    assert result["feedback"] == list(PICK_PHASES), "one feedback message per phase, in order"
    assert result["phases_completed"] == list(PICK_PHASES)
    assert result["target_label"] == "sim: white_cube_small"
    for index, phase in enumerate(PICK_PHASES):
        assert f"phase {index + 1}/{len(PICK_PHASES)}: {phase}" in text


def test_cancelled_pick_stops_the_arm(sim: RosProcess, tmp_path: Path) -> None:
    code, result, text = _pick(tmp_path, "green_box", "green box", "--cancel-after-phase", "grasp")
    assert code == 1, text
    assert result["status"] == "canceled"
    assert result["failure"] == "stopped" and not result["success"]
    assert result["failed_phase"] in ("grasp", "lift")  # the cancel lands within a control step or two
    assert "retreat" not in result["feedback"] and "place" not in result["feedback"]
    assert result["phases_completed"] == ["approach"] or result["phases_completed"] == ["approach", "grasp"]
    assert not result["in_tray"]
    # the arm stays where it stopped: joint states after the cancel do not change
    samples = _joint_samples(2.0)
    assert len(samples) >= 20, f"too few joint states from ros-sim ({len(samples)} in 2 s at 30 Hz)"
    drift = np.abs(np.asarray(samples[-1]) - np.asarray(samples[0])).max()
    assert drift < 1e-6, f"the arm kept moving after the cancel (drift {drift})"
    assert "pick cancel requested" in sim.text()


def test_bad_goals_fail_without_moving_the_arm(sim: RosProcess, tmp_path: Path) -> None:
    code, result, _ = _pick(tmp_path, "empty", "   ")
    assert code == 1 and result["status"] == "aborted"
    assert (result["failed_phase"], result["failure"]) == ("detect", "bad_goal")
    code, result, _ = _pick(tmp_path, "unknown", "purple elephant")
    assert code == 1 and result["failure"] == "bad_goal" and "elephant" in result["reason"]
    code, result, _ = _pick(tmp_path, "absent", "purple mug")
    assert code == 1 and result["failure"] == "no_detection" and result["feedback"] == []
    # a grasp override is checked like any candidate: one out of reach is refused before the arm moves
    code, result, _ = _pick(tmp_path, "override", "red mug", "--grasp-pose", "3", "3", "1", "0", "0", "0", "1")
    assert code == 1 and (result["failed_phase"], result["failure"]) == ("plan", "no_valid_grasp")
    assert "grasp override refused" in result["reason"] and result["feedback"] == []
