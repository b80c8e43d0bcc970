"""``pick-console --camera ros --arm ros`` when the cell's process dies: ``ros-sim`` is killed with
SIGKILL under a live console session (the session the CLI builds: ``ros.cli.camera_cell_factory``
over :class:`ros.cell.RosCell`). The status line says the cell is gone within seconds, a Detect and
an Execute fail within bounded times instead of hanging, nothing moves; a fresh ``ros-sim`` on the
same graph brings it back ("The cell is back"), and Detect and Execute work again without restarting
the console."""

from __future__ import annotations

import argparse
import os
import signal
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

from ros.testing import RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = pytest.mark.slow

if TYPE_CHECKING:
    from console.session import Session

SEED = 1  # red_domino_small, black_lego_brick_medium, red_ball_medium: each picked on ros-sim
SIM_ARGS = ["ros-sim", "--no-pick", "--seed", str(SEED), "--objects", "3", "--graspable-only", "--no-realtime"]
QUERY = "the red ball"
GONE_WITHIN_S = 5.0
COMMAND_WITHIN_S = 20.0
BACK_WITHIN_S = 30.0


def wait_for(condition: Callable[[], bool], timeout_s: float, what: str) -> float:
    """Seconds until ``condition()``; AssertionError after ``timeout_s``."""
    started = time.monotonic()
    while not condition():
        if time.monotonic() - started > timeout_s:
            raise AssertionError(f"timed out after {timeout_s:.0f} s waiting for {what}")
        time.sleep(0.05)
    return time.monotonic() - started


def refused(session: Session, command: Callable[[], object], what: str) -> float:
    """Run ``command`` and check the session refused it (a SessionError, its message on the status line
    as an error, nothing left busy); the seconds it took. Another exception escaping the session is what
    the GUI shows as an internal error."""
    from console.session import SessionError

    started = time.monotonic()
    try:
        command()
    except SessionError:
        pass
    except Exception as exc:
        raise AssertionError(f"{what} on a gone cell escaped the session as {type(exc).__name__}: {exc} "
                             f"(status line: {session.status!r})") from exc
    else:
        raise AssertionError(f"{what} on a gone cell was not refused; status line: {session.status!r}")
    took = time.monotonic() - started
    snapshot = session.snapshot()
    assert snapshot.busy is None, snapshot.busy
    assert snapshot.status_is_error, f"after {what}: {snapshot.status!r}"
    return took


class Sims:
    """The ``ros-sim`` processes of one test, each stopped and reaped at the end whatever happened."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.started: list[RosProcess] = []

    def start(self) -> RosProcess:
        process = RosProcess(SIM_ARGS, self.directory / f"sim-{len(self.started)}.log")
        self.started.append(process)
        process.wait_for("ros-sim ready", 180)
        return process

    def kill_9(self, process: RosProcess) -> None:
        os.kill(process.proc.pid, signal.SIGKILL)
        assert process.proc.wait(timeout=10) == -signal.SIGKILL
        process.stop()  # closes its log

    def stop_all(self) -> None:
        for process in self.started:
            process.stop()


@pytest.fixture()
def sims(tmp_path: Path) -> Iterator[Sims]:
    running = Sims(tmp_path)
    try:
        yield running
    finally:
        running.stop_all()


def test_console_says_the_cell_is_gone_fails_fast_and_takes_it_back(sims: Sims, tmp_path: Path) -> None:
    from console.session import Session, SessionConfig
    from core.trajectory import HARDWARE_SPEED_SCALE
    from recordings import read_recording
    from ros.cell import RosCell
    from ros.cli import camera_cell_factory

    first = sims.start()
    ros_env()
    # What `pick-console --camera ros --arm ros` builds (console/cli.py _serve).
    factory = camera_cell_factory(argparse.Namespace(camera="ros", arm="ros", arm_config=None))
    assert factory is not None
    record = tmp_path / "gone.rrd"
    session = Session(SessionConfig(record_path=record, speed_scale=HARDWARE_SPEED_SCALE), cell_factory=factory)
    try:
        cell = session.cell
        assert isinstance(cell, RosCell)
        result = session.detect(QUERY)  # also loads the model, so the timed Detect below is only its wait
        assert result.detections, session.status
        assert session.wait_for_motion(60), "the motion preview never finished"
        preview = session.snapshot().motion
        assert preview is not None and preview.ok, session.status
        assert cell.status().ok

        # kill -9: no goodbye on the graph; the health watch must notice the silence.
        killed = time.monotonic()
        sims.kill_9(first)
        wait_for(lambda: session.status.startswith("The cell is gone"), GONE_WITHIN_S, "'The cell is gone' on the status line")
        assert session.snapshot().status_is_error
        assert not cell.status().ok
        positions = cell.ros_arm.arm_positions()  # the last joints the arm reported

        # A Detect now is refused, though the last frame is younger than the camera's max_age_s and would
        # pass for a current one; and neither Detect nor Execute waits long for a cell that is gone.
        took = refused(session, lambda: session.detect(QUERY), "Detect")
        assert took < COMMAND_WITHIN_S, f"Detect on a gone cell took {took:.1f} s"
        snapshot = session.snapshot()
        assert snapshot.selected_grasp_index is not None, "a failed Detect must keep the last selection"

        # Execute on the selection from before: refused, and nothing was sent to the arm.
        took = refused(session, session.execute, "Execute")
        assert took < COMMAND_WITHIN_S, f"Execute on a gone cell took {took:.1f} s"
        assert session.episodes == [], "an episode was recorded for a pick that never started"
        assert (cell.ros_arm.arm_positions() == positions).all()
        assert time.monotonic() - killed < 60.0

        # The same ros-sim again: same graph, new process, new action servers.
        sims.start()
        back = wait_for(lambda: session.status.startswith("The cell is back"), BACK_WITHIN_S,
                        "'The cell is back' on the status line")
        assert not session.snapshot().status_is_error
        assert cell.status().ok
        assert session.cell is cell, "the console kept its cell: nothing was rebuilt"

        result = session.detect(QUERY)
        assert result.detections, session.status
        assert session.wait_for_motion(60), "the motion preview never finished"
        outcome = session.execute()
        assert outcome.success, f"{outcome.describe()} ({session.status}; back after {back:.1f} s)"
        assert session.status.startswith("Pick succeeded"), session.status
    finally:
        session.close()

    events = read_recording(record, allow_incomplete=True).events
    assert any("cell gone: the arm is gone" in e for e in events), events
    assert any("cell back" in e for e in events), events
