"""The real ``pick-console --camera ros --arm ros`` in headless Chromium, with ``ros-sim`` as the cell in
another process: an operator types what to pick, Detects and Executes, and the pick succeeds, judged
from the sensors. Then ``ros-sim`` is killed with SIGKILL: the page says the cell is gone, still takes
commands (a Detect ends in an error within a bounded time, never a hang), and says the cell is back
once a new ``ros-sim`` runs, after which Detect works again.

Both processes are started as an operator would (``python -m console``, ``python -m ros.cli ros-sim``)
on this test session's own ROS graph (``ros.testing.ros_env``: a random domain, discovery limited to
this machine); the console listens on 127.0.0.1 only, on a free port. ``ros-sim`` runs in step with
the wall clock (no ``--no-realtime``): the console is then watched as on a real arm, the live camera
and the status line following a motion that takes its planned time, and the sim does not take a
whole core from Chromium and the console while a goal runs.

Needs Debian's chromium at /usr/bin/chromium (never a downloaded browser).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import pytest

from benchmarks.browser import CHROMIUM, field_input, launch_chromium
from ros.testing import REPO, RosProcess, require_or_skip, ros_env

require_or_skip()

pytestmark = [
    pytest.mark.slow,
    pytest.mark.browser,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="Debian chromium not installed (scripts/setup.sh --dev)"),
]

SEED = 2  # blue_mug_small, blue_ball_medium, blue_domino_small: each picked on ros-sim
SIM_ARGS = ["ros-sim", "--no-pick", "--seed", str(SEED), "--objects", "3", "--graspable-only"]
SIZES = ("small", "medium", "large")


def query_for(name: str) -> str:
    """An object's catalogue name as an operator says it: 'blue_mug_small' -> 'the blue mug'."""
    words = name.split("_")
    if len(words) > 1 and words[-1] in SIZES:
        words = words[:-1]
    return "the " + " ".join(words)


def object_names(sim: RosProcess) -> list[str]:
    line = next(line for line in sim.text().splitlines() if "ros-sim ready" in line)
    found = re.search(r"objects \(([^)]*)\)", line)
    assert found is not None, line
    return found.group(1).split(", ")


class Console:
    """``python -m console ARGS`` (what ``pick-console`` runs) with its output in a file; always reaped."""

    def __init__(self, args: list[str], log_path: Path) -> None:
        self.log_path = log_path
        self._log: IO[bytes] = open(log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "console", *args], cwd=REPO, env=ros_env(), stdin=subprocess.DEVNULL,
            stdout=self._log, stderr=subprocess.STDOUT,
        )

    def text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, lines: int = 30) -> str:
        return "\n".join(self.text().splitlines()[-lines:])

    def wait_url(self, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            found = re.search(r"Console ready: (http://127\.0\.0\.1:\d+/\S*)", self.text())
            if found is not None:
                return found.group(1)
            if self.proc.poll() is not None:
                raise AssertionError(f"the console exited ({self.proc.returncode}):\n{self.tail()}")
            time.sleep(0.2)
        raise AssertionError(f"the console was not ready within {timeout_s:.0f} s:\n{self.tail()}")

    def stop(self) -> int | None:
        """Ctrl+C (the console shuts down), then SIGKILL; always reaps it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode


class Processes:
    """Every process one test starts, stopped and reaped at its end whatever happened."""

    def __init__(self, directory: Path) -> None:
        self.directory = directory
        self.sims: list[RosProcess] = []
        self.console: Console | None = None

    def start_sim(self) -> RosProcess:
        sim = RosProcess(SIM_ARGS, self.directory / f"sim-{len(self.sims)}.log")
        self.sims.append(sim)
        sim.wait_for("ros-sim ready", 180)
        return sim

    def start_console(self) -> str:
        self.console = Console(
            ["--camera", "ros", "--arm", "ros", "--no-token", "--host", "127.0.0.1", "--port", "0", "--no-record",
             "--quiet"],
            self.directory / "console.log",
        )
        return self.console.wait_url(240)

    def kill_9(self, sim: RosProcess) -> None:
        os.kill(sim.proc.pid, signal.SIGKILL)
        assert sim.proc.wait(timeout=10) == -signal.SIGKILL
        sim.stop()  # closes its log

    def stop_all(self) -> None:
        if self.console is not None:
            self.console.stop()
        for sim in self.sims:
            sim.stop()

    def where(self) -> str:
        """The console's output, for a failure's message."""
        return "console:\n" + (self.console.tail() if self.console is not None else "(not started)")


@pytest.fixture()
def processes(tmp_path: Path) -> Iterator[Processes]:
    running = Processes(tmp_path)
    try:
        yield running
    finally:
        running.stop_all()


def status_text(page: Any) -> str:
    locator = page.locator("p", has_text="Status:").or_(page.locator("p", has_text="Error:"))
    return str(locator.first.inner_text())


def wait_status(page: Any, needle: str, timeout_s: float, processes: Processes) -> str:
    deadline = time.monotonic() + timeout_s
    text = ""
    while time.monotonic() < deadline:
        text = status_text(page)
        if needle.lower() in text.lower():
            return text
        page.wait_for_timeout(100)
    raise AssertionError(f"the status never showed {needle!r} within {timeout_s:.0f} s; last: {text!r}\n{processes.where()}")


def detect(page: Any, query: str, processes: Processes, timeout_s: float = 120.0) -> str:
    """Type the query, press Detect, wait for the grasps. viser sends the text through a throttled slot:
    a click that comes too soon may reach the server before it (the server then says the query is
    empty, and the click is made again)."""
    assert "grasps valid" not in status_text(page), "the last Detect's grasps are still on the status line"
    for _ in range(3):
        field_input(page, "Query").fill(query)
        page.wait_for_timeout(500)
        page.get_by_role("button", name="Detect").click()
        deadline = time.monotonic() + timeout_s
        text = ""
        while time.monotonic() < deadline:
            text = status_text(page)
            if "query is empty" in text.lower():
                break
            if "grasps valid" in text:
                return text
            if "nothing matches" in text.lower() or "no objects found" in text.lower():
                raise AssertionError(f"Detect {query!r}: {text}\n{processes.where()}")
            page.wait_for_timeout(100)
        else:
            raise AssertionError(f"no grasps for {query!r} within {timeout_s:.0f} s; last: {text!r}\n{processes.where()}")
    raise AssertionError(f"the query {query!r} never reached the console\n{processes.where()}")


def test_pick_on_ros_then_the_cell_dies_and_comes_back(processes: Processes) -> None:
    from playwright.sync_api import sync_playwright

    sim = processes.start_sim()
    query = query_for(object_names(sim)[0])
    url = processes.start_console()
    assert url.startswith("http://127.0.0.1:")
    with sync_playwright() as p:
        browser = launch_chromium(p)
        try:
            page = browser.new_page(viewport={"width": 1500, "height": 950})
            page.goto(url)
            detect_button = page.get_by_role("button", name="Detect")
            detect_button.wait_for(timeout=120_000)
            with contextlib.suppress(Exception):  # no token: the first browser is the operator
                page.get_by_text("You are the operator").first.wait_for(timeout=30_000)

            # The operator's pick, judged from the arm's and the camera's sensors.
            detect(page, query, processes)
            wait_status(page, "Motion planned and checked", 120, processes)
            page.get_by_role("button", name="Execute").click()
            wait_status(page, "Executing", 30, processes)
            done = wait_status(page, "Pick ", 300, processes)
            assert "Pick succeeded" in done, f"{done}\n{processes.where()}"

            # kill -9 the cell: the page says so and keeps answering.
            killed = time.monotonic()
            processes.kill_9(sim)
            gone = wait_status(page, "The cell is gone", 10, processes)
            assert gone.startswith("Error:"), gone
            page.wait_for_timeout(max(0.0, 3.0 - (time.monotonic() - killed)) * 1000)  # the last frame is stale
            assert detect_button.is_enabled(), "Detect is disabled while nothing runs"
            detect_button.click()
            clicked = time.monotonic()
            text, saw_busy = "", False
            while time.monotonic() - clicked < 20.0:
                page.wait_for_timeout(200)
                text, enabled = status_text(page), detect_button.is_enabled()
                saw_busy = saw_busy or not enabled
                # The click was taken (Detect ran: the button was disabled a while, or it was refused at
                # once, saying why), and it ended in an error naming the cell or its camera.
                taken = saw_busy or re.search(r"cannot detect|camera frame", text, re.IGNORECASE)
                if taken and enabled and text.startswith("Error:") and re.search(r"gone|camera frame", text):
                    break
            else:
                raise AssertionError(f"Detect on a dead cell did not end in an error within 20 s (busy seen: {saw_busy}); "
                                     f"last: {text!r}\n{processes.where()}")

            # A new ros-sim on the same graph: the page says the cell is back, and Detect works again.
            processes.start_sim()
            wait_status(page, "The cell is back", 60, processes)
            detect(page, query, processes)
        finally:
            browser.close()
    console = processes.console
    assert console is not None and console.proc.poll() is None, f"the console died\n{processes.where()}"
