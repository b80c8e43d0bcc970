"""The `pick-console` command: help, argument errors, start-up, and replay of a recording."""

from __future__ import annotations

import http.cookiejar
import re
import signal
import ssl
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from console.cli import main
from tests.support.served import OPENSSL, self_signed_certificate

PICK_CONSOLE = [sys.executable, "-m", "console"]


def run_cli(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*PICK_CONSOLE, *args], capture_output=True, text=True, timeout=timeout)


def test_help_explains_flags_without_loading_the_stack() -> None:
    done = run_cli("--help", timeout=30)
    assert done.returncode == 0
    for flag in ("--seed", "--objects", "--model", "--port", "--record", "--threshold", "--speed-scale"):
        assert flag in done.stdout
    assert "replay" in done.stdout and "--camera {sim,ros}" in done.stdout and "ros-sim" in done.stdout
    probe = subprocess.run(
        [sys.executable, "-c",
         "import sys, console.cli; print('pybullet' in sys.modules, 'torch' in sys.modules, 'rclpy' in sys.modules)"],
        capture_output=True, text=True, timeout=30,
    )
    assert probe.stdout.strip() == "False False False"


@pytest.mark.parametrize("command", ["ros-sim", "ros-detect", "ros-pick", "export"])
def test_the_ros_bridge_commands_are_pick_console_subcommands(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, "--help"]) == 0
    assert f"pick-console {command}" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--objects", "0"], "--objects must be between 1 and 10"),
        (["--threshold", "1.5"], "--threshold must be in [0, 1]"),
        (["--seed", "-3"], "--seed must be non-negative"),
        (["--speed-scale", "0"], "--speed-scale must be in (0, 1]"),
        (["--speed-scale", "1.5"], "--speed-scale must be in (0, 1]"),
        (["--speed-scale", "nan"], "--speed-scale must be in (0, 1]"),
    ],
)
def test_bad_arguments_are_refused_clearly(args: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(args) == 2
    assert message in capsys.readouterr().err


def test_missing_model_directory_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "no-such-model"
    done = run_cli("--model", str(missing), "--no-record", "--port", "0")
    assert done.returncode == 2
    assert "error:" in done.stderr and str(missing) in done.stderr
    assert "Traceback" not in done.stderr


def test_replay_bad_files_are_clear_errors(tmp_path: Path) -> None:
    missing = run_cli("replay", str(tmp_path / "nope.rrd"), "--summary", timeout=30)
    assert missing.returncode == 2 and "not found" in missing.stderr and "Traceback" not in missing.stderr
    junk = tmp_path / "junk.rrd"
    junk.write_text("not a recording\n")
    bad = run_cli("replay", str(junk), "--summary", timeout=30)
    assert bad.returncode == 2 and "error:" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_console_starts_serves_records_and_replays(tmp_path: Path) -> None:
    record = tmp_path / "cli.rrd"
    proc = subprocess.Popen(
        [*PICK_CONSOLE, "--port", "0", "--seed", "2", "--objects", "3", "--record", str(record), "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        url = None
        rest: list[str] = []
        deadline = time.monotonic() + 120
        stdout = proc.stdout
        assert stdout is not None
        while time.monotonic() < deadline and url is None:
            line = stdout.readline()
            if not line:
                break
            match = re.search(r"Console ready: (http://\S+)", line)
            url = match.group(1) if match else None
        assert url, "the console never said it was ready"
        # Keep reading its output: a full pipe would block the console's next write (and its exit).
        drain = threading.Thread(target=lambda: rest.extend(stdout), daemon=True)
        drain.start()
        assert url.startswith("http://127.0.0.1:"), "binds to localhost by default"
        assert "?token=" in url, "the URL carries the session token, as Jupyter's does"
        bare = urllib.request.urlopen(url.split("?")[0], timeout=10).read().decode()
        assert 'name="token"' in bare and "viser" not in bare.lower(), "without the token: only the sign-in page"
        # With it: the token is swapped for a cookie and the console's page is served.
        opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar()))
        page = opener.open(url, timeout=30).read().decode()
        assert "<html" in page.lower() and len(page) > 100_000
    finally:
        # SIGTERM, not SIGINT: a test runner started in the background has SIGINT ignored, and its
        # children inherit that. The console treats both alike.
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError(f"the console did not exit on SIGTERM; its last output: {rest[-10:]}") from None
    assert proc.returncode == 0
    drain.join(10)
    assert any("Shutting down" in line for line in rest), rest[-5:]
    summary = run_cli("replay", str(record), "--summary", "--verbose", timeout=60)
    assert summary.returncode == 0, summary.stderr
    assert "world/camera/image" in summary.stdout  # the start-up frame was recorded


@pytest.mark.slow
@pytest.mark.skipif(OPENSSL is None, reason="needs the openssl command line for a self-signed certificate")
def test_certfile_and_keyfile_serve_https(tmp_path: Path) -> None:
    cert, key = self_signed_certificate(tmp_path)
    proc = subprocess.Popen(
        [*PICK_CONSOLE, "--port", "0", "--objects", "2", "--no-record", "--quiet", "--certfile", str(cert),
         "--keyfile", str(key)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        stdout = proc.stdout
        assert stdout is not None
        url, deadline = None, time.monotonic() + 120
        while time.monotonic() < deadline and url is None:
            line = stdout.readline()
            if not line:
                break
            match = re.search(r"Console ready: (\S+)", line)
            url = match.group(1) if match else None
        assert url is not None and url.startswith("https://127.0.0.1:") and "?token=" in url, url
        threading.Thread(target=lambda: list(stdout), daemon=True).start()  # keep the pipe drained
        trusting = ssl.create_default_context(cafile=str(cert))
        bare = urllib.request.urlopen(url.split("?")[0], timeout=10, context=trusting).read().decode()
        assert 'name="token"' in bare, "over HTTPS: the sign-in page"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0
