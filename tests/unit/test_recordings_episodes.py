"""Episodes read back from a recording, the summary printed from them, and crash safety."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from recordings import RecordingError, SessionRecorder, read_episodes, read_recording, summarize_recording

EPISODE = {
    "episode": 0,
    "query": "the red cube",
    "object": "proposal 1 (sim: red_cube_small)",
    "grasp": "top at [0.330, -0.200, 0.030]",
    "grasp_score": 0.94,
    "adjusted": True,
    "detect_ms": 81.0,
    "plan_ms": 35.0,
    "execute_wall_s": 0.6,
    "success": False,
    "failed_phase": "lift",
    "failure": "slipped_on_lift",
    "reason": "object slipped out of the gripper",
    "sim_seconds": 6.5,
}


def test_episodes_round_trip_and_summary(tmp_path: Path) -> None:
    path = tmp_path / "episodes.rrd"
    with SessionRecorder(path) as recorder:
        recorder.log_query("the red cube")
        recorder.log_episode(EPISODE)
        recorder.log_episode(EPISODE | {"episode": 1, "success": True, "failed_phase": None, "failure": None, "reason": "placed in the tray", "adjusted": False})
    episodes = read_episodes(path)
    assert [e.index for e in episodes] == [0, 1]
    first, second = episodes
    assert first.query == "the red cube" and first.failed_phase == "lift" and first.adjusted
    assert first.object_label.endswith("red_cube_small)") and first.grasp_score == pytest.approx(0.94)
    assert first.failure == "slipped_on_lift"
    assert second.success and second.failed_phase is None and second.failure is None
    summary = summarize_recording(read_recording(path))
    lines = summary.splitlines()
    assert "2 episode(s)" in lines[1]
    assert "#0 'the red cube'" in lines[2] and "FAILED at lift (slipped_on_lift): object slipped" in lines[2]
    assert "(adjusted by operator)" in lines[2] and "detect 81 ms" in lines[2]
    assert "#1 'the red cube'" in lines[3] and "success" in lines[3]


def test_a_killed_session_keeps_every_finished_step(tmp_path: Path) -> None:
    # The recorder flushes each finished step when the next begins; a process killed mid-session
    # leaves a file without its footer that still reads back with all completed steps.
    path = tmp_path / "killed.rrd"
    script = textwrap.dedent(
        f"""
        import os
        from recordings import SessionRecorder
        rec = SessionRecorder({str(path)!r})
        for i in range(5):
            rec.log_event(f"step {{i}}")
        rec.log_event("in flight")  # flushes step 4; this one may be lost
        os._exit(9)
        """
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 9, done.stderr
    with pytest.raises(RecordingError):
        read_recording(path)  # no footer: refused unless the caller accepts an incomplete file
    recording = read_recording(path, allow_incomplete=True)
    assert not recording.complete
    assert recording.events[:5] == [f"step {i}" for i in range(5)]
