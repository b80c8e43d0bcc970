"""Test support for the ROS 2 side: an isolated loopback graph and the processes on it.

- :func:`require_or_skip`: skip a test module with the install command when the extra is missing, or fail
  it when ``CI=true`` (CI installs the extra, so a missing one is a broken install, not a skip).
- :func:`ros_env`: one random ``ROS_DOMAIN_ID`` per test session and discovery limited to this machine
  (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, no static peers), set in ``os.environ`` for in-process
  nodes and returned for subprocesses, so a test graph never meets another one (another engineer's test
  run on the same machine included) and its traffic stays on loopback.
- :class:`RosProcess`: ``python -m ros.cli ...`` in a subprocess with its log in a file, waited on
  for its ready line, stopped with SIGINT (then killed) and always reaped.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import random
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import IO

from ros._require import missing_ros, require_rosbags

REPO = Path(__file__).resolve().parents[1]
_DOMAIN_ID: int | None = None


def require_or_skip(*, interfaces: bool = True, rosbags_only: bool = False) -> None:
    """At a test module's top: skip it (or, under CI=true, fail it) when the ROS 2 extra is missing."""
    import pytest

    if rosbags_only:
        try:
            require_rosbags()
            message = None
        except RuntimeError as exc:
            message = str(exc)
    else:
        message = missing_ros(interfaces=interfaces)
    if message is None:
        _preimport_parser()
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"CI=true but the ROS 2 extra is not usable: {message}", pytrace=False)
    pytest.skip(f"ROS 2 extra not installed: {message}", allow_module_level=True)


def _preimport_parser() -> None:
    """rclpy imports rosidl_parser, whose lark-parser 0.12 imports the deprecated sre_parse: import it
    once here, its DeprecationWarning silenced, so it does not land in every ROS test's warnings."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        with contextlib.suppress(ImportError):
            importlib.import_module("rosidl_parser.parser")


def ros_env() -> dict[str, str]:
    """The environment for this session's test graph (also applied to ``os.environ``)."""
    global _DOMAIN_ID
    if _DOMAIN_ID is None:
        # 1-200: valid for every RMW (Fast DDS ports for domains above 232 overflow); avoid 0, the default
        _DOMAIN_ID = random.SystemRandom().randint(1, 200)
    values = {
        "ROS_DOMAIN_ID": str(_DOMAIN_ID),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "ROS_STATIC_PEERS": "",
        "HF_HUB_OFFLINE": "1",
        "TRANSFORMERS_OFFLINE": "1",
    }
    os.environ.update(values)
    os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated; RANGE above is its replacement
    from ros.launch import default_discovery

    default_discovery()  # and the nodes' Fast DDS profile (shared memory + loopback UDP), as the CLI does
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, [os.environ.get("PYTHONPATH")])])
    env["PYTHONUNBUFFERED"] = "1"
    return env


class RosProcess:
    """One ``python -m ros.cli ARGS`` (or ``python SCRIPT``) process on the test graph."""

    def __init__(self, args: list[str], log_path: Path, *, script: Path | None = None) -> None:
        self.log_path = Path(log_path)
        self._log: IO[bytes] = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        command = [sys.executable, str(script), *args] if script is not None else [sys.executable, "-m", "ros.cli", *args]
        self.proc = subprocess.Popen(
            command, cwd=REPO, env=ros_env(), stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT
        )

    def text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, lines: int = 40) -> str:
        return "\n".join(self.text().splitlines()[-lines:])

    def wait_for(self, needle: str, timeout_s: float) -> None:
        """Wait until the log holds ``needle``; AssertionError with the log's tail otherwise."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if needle in self.text():
                return
            if self.proc.poll() is not None:
                raise AssertionError(f"process exited ({self.proc.returncode}) before '{needle}':\n{self.tail()}")
            time.sleep(0.2)
        raise AssertionError(f"no '{needle}' within {timeout_s:.0f} s:\n{self.tail()}")

    def wait(self, timeout_s: float) -> int:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop()
            raise AssertionError(f"process still running after {timeout_s:.0f} s:\n{self.tail()}") from None

    def stop(self, timeout_s: float = 15.0) -> int | None:
        """SIGINT (rclpy shuts down cleanly), then SIGKILL; always reaps the process."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode

    def __enter__(self) -> RosProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
