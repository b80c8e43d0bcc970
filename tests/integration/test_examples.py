"""The examples run as a user runs them (a fresh interpreter, from the repository root) and say what they did."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
EXAMPLES = REPO / "examples"


def run_example(name: str, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    # The checkout first on the path: the examples under test, not whatever copy is installed.
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
    env |= {"HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1"}
    return subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def test_examples_are_numbered_and_documented() -> None:
    names = sorted(p.name for p in EXAMPLES.glob("*.py"))
    assert names[:2] == ["00_headless_session.py", "01_replay.py"], names
    for name in names:
        assert re.match(r"\d\d_[a-z_]+\.py$", name), f"{name}: examples are named NN_what_it_shows.py"
        text = (EXAMPLES / name).read_text()
        assert text.startswith('"""') and "Features:" in text, f"{name}: a module docstring with a Features list"
        assert "def main(" in text and 'if __name__ == "__main__":' in text, f"{name}: built around main()"


@pytest.mark.parametrize("name", ["00_headless_session.py", "01_replay.py"])
def test_example_help_answers_without_heavy_imports(name: str) -> None:
    proc = run_example(name, "--help", timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "usage:" in proc.stdout


@pytest.fixture(scope="module")
def headless_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str], Path]:
    record = tmp_path_factory.mktemp("examples") / "example.rrd"
    return run_example("00_headless_session.py", "--seed", "0", "--query", "red cube", "--record", str(record)), record


@pytest.mark.slow
def test_headless_session_picks_the_red_cube(headless_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    proc, record = headless_run
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-3000:]}"
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("scene: seed 0, 6 objects:") and "red_cube" in lines[0]
    assert any(line.startswith("detect 'red cube': ") for line in lines), proc.stdout
    assert any(re.match(r"grasp #\d+: (top|side), score \d\.\d\d", line) for line in lines), proc.stdout
    assert any(line.startswith("outcome: success") for line in lines), proc.stdout
    assert f"recording: {record}" in lines
    assert record.stat().st_size > 0


@pytest.mark.slow
def test_replay_reads_the_episode_back(headless_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    _, record = headless_run
    proc = run_example("01_replay.py", str(record), "--verbose", timeout=120)
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-3000:]}"
    lines = proc.stdout.splitlines()
    assert lines[0].startswith(f"recording: {record} (") and "step" in lines[0]
    assert "episodes: 1" in lines
    episode = lines[lines.index("episodes: 1") + 1]
    assert "'red cube'" in episode and "success" in episode, episode
    assert "world/camera/image" in proc.stdout  # --verbose: the entity paths


@pytest.mark.slow
def test_replay_without_a_file_records_one_pick_first() -> None:
    proc = run_example("01_replay.py", "--query", "red cube")
    assert proc.returncode == 0, f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr[-3000:]}"
    assert proc.stdout.startswith("no recording given: recording one pick")
    assert "outcome: success" in proc.stdout and "episodes: 1" in proc.stdout


def test_replay_of_a_missing_file_says_so(tmp_path: Path) -> None:
    proc = run_example("01_replay.py", str(tmp_path / "nope.rrd"), timeout=60)
    assert proc.returncode == 2
    assert proc.stdout.startswith("error:") and "nope.rrd" in proc.stdout
