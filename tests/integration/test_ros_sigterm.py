"""Every ROS command stops on SIGTERM as it does on Ctrl+C: what ``ros2 launch``, systemd and container
runtimes send. Each process runs on the test's loopback graph and is always reaped."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from ros.testing import RosProcess, require_or_skip

require_or_skip()

pytestmark = pytest.mark.slow

STOP_WITHIN_S = 5.0
"""Far above a clean shutdown's time, far below the seconds a process ignoring SIGTERM keeps running."""


@pytest.mark.parametrize(
    ("args", "ready"),
    [
        (["ros-sim", "--seed", "3", "--objects", "2", "--no-pick", "--rate", "5", "--tiny-renderer"], "ros-sim ready"),
        (["ros-detect", "--threads", "1"], "ros-detect ready"),
    ],
    ids=["ros-sim", "ros-detect"],
)
def test_sigterm_stops_a_ros_command_cleanly(args: list[str], ready: str, tmp_path: Path) -> None:
    with RosProcess(args, tmp_path / "process.log") as process:
        process.wait_for(ready, timeout_s=120)
        started = time.monotonic()
        process.proc.send_signal(signal.SIGTERM)
        code = process.wait(STOP_WITHIN_S)
        took = time.monotonic() - started
    assert code == 0, process.tail()
    assert took < STOP_WITHIN_S, f"{took:.1f} s"
