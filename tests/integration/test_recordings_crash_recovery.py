"""Nothing lost when things break: kill -9 at any moment, a cut at any byte, a disk that fills up.

After a crash every episode finished before it reads back (``replay --summary`` says the file is
incomplete and shows what is there) and ``recover`` writes a copy that ``rerun rrd verify`` accepts.
A write failure mid-session keeps the session running and says that recording stopped.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from recordings import read_episodes, read_recording, verify_recording
from recordings.recovery import recover_recording, recovered_path_for, scan_recording

PICK_CONSOLE = [sys.executable, "-m", "console"]
REPO = Path(__file__).resolve().parents[2]

WRITER = textwrap.dedent(
    """
    import sys
    from recordings import SessionRecorder
    from tests.integration.test_recordings_session import make_frame, make_result
    rec = SessionRecorder(sys.argv[1])
    rec.send_blueprint()
    i = 0
    while True:  # a session that never ends: it is killed
        rec.log_frame(make_frame())
        rec.log_detections(make_result())
        rec.log_event(f"execute {i}")
        rec.log_outcome({"success": True})
        rec.log_episode({"episode": i, "query": "the red mug", "success": True})
        print(f"DONE {i}", flush=True)
        i += 1
    """
)


def start_writer(path: Path) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True, env=env, cwd=REPO)


def test_kill_9_at_random_moments_keeps_every_finished_episode(tmp_path: Path) -> None:
    rng = random.Random(13)
    for round_ in range(3):
        path = tmp_path / f"killed-{round_}.rrd"
        proc = start_writer(path)
        assert proc.stdout is not None
        first = proc.stdout.readline()  # running: at least one episode is done
        assert first.startswith("DONE"), first
        time.sleep(rng.uniform(0.05, 1.5))
        os.kill(proc.pid, signal.SIGKILL)
        rest, _ = proc.communicate(timeout=30)
        done = 1 + rest.count("DONE")
        recording = read_recording(path, allow_incomplete=True)
        assert not recording.complete
        assert len(read_episodes(recording)) >= done, (round_, done)
        report = recover_recording(path)
        verify_recording(report.output)
        assert report.output == recovered_path_for(path) and len(read_episodes(report.output)) >= done


def test_a_cut_at_any_byte_reads_back_and_recovers(tmp_path: Path) -> None:
    from recordings import SessionRecorder
    from tests.integration.test_recordings_session import make_frame, make_result

    full = tmp_path / "full.rrd"
    with SessionRecorder(full) as rec:
        for i in range(4):
            rec.log_frame(make_frame())
            rec.log_detections(make_result())
            rec.log_episode({"episode": i, "query": "q", "success": True})
    data = full.read_bytes()
    ends = []  # where each episode's message ends: a cut after it must keep it
    for cut in sorted(random.Random(5).sample(range(64, len(data) - 1), 8)):
        path = tmp_path / f"cut-{cut}.rrd"
        path.write_bytes(data[:cut])
        scan = scan_recording(path)
        assert not scan.complete and scan.intact_bytes <= cut
        episodes = read_episodes(read_recording(path, allow_incomplete=True))
        report = recover_recording(path)
        verify_recording(report.output)
        assert len(read_episodes(report.output)) == len(episodes)
        ends.append((cut, len(episodes)))
    counts = [n for _, n in ends]
    assert counts == sorted(counts) and counts[-1] >= 3, ends  # later cuts keep more, never fewer


def test_replay_summary_says_incomplete_and_recover_writes_a_verified_copy(tmp_path: Path) -> None:
    path = tmp_path / "cut.rrd"
    proc = start_writer(path)
    assert proc.stdout is not None
    for _ in range(3):
        proc.stdout.readline()
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    summary = subprocess.run([*PICK_CONSOLE, "replay", str(path), "--summary"], capture_output=True, text=True, timeout=60)
    assert summary.returncode == 0, summary.stderr
    assert "incomplete" in summary.stdout and "episode(s)" in summary.stdout
    assert "Traceback" not in summary.stderr
    recovered = subprocess.run([*PICK_CONSOLE, "recover", str(path)], capture_output=True, text=True, timeout=120)
    assert recovered.returncode == 0, recovered.stderr
    assert "passes rerun rrd verify" in recovered.stdout
    verify_recording(recovered_path_for(path))
    again = subprocess.run([*PICK_CONSOLE, "recover", str(path)], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "already exists" in again.stderr  # never overwritten silently


WRITE_FAILURE = textwrap.dedent(
    """
    import resource, signal, sys, time
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    from recordings import SessionRecorder
    from tests.integration.test_recordings_session import make_frame, make_result
    rec = SessionRecorder(sys.argv[1])
    rec.file_flush_timeout_s = 2.0
    rec.on_failure(lambda reason: print("FAILED", reason, flush=True))
    rec.log_episode({"episode": 0, "query": "q", "success": True})
    resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))  # the disk is full from here on
    started = time.monotonic()
    for i in range(1, 8):
        rec.log_frame(make_frame())
        rec.log_detections(make_result())
        rec.log_episode({"episode": i, "query": "q", "success": True})
    print("KEPT GOING", round(time.monotonic() - started, 1), rec.failure is not None, flush=True)
    rec.close()
    print("CLOSED", flush=True)
    """
)


def test_a_write_failure_stops_recording_but_not_the_caller(tmp_path: Path) -> None:
    path = tmp_path / "full-disk.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    done = subprocess.run([sys.executable, "-c", WRITE_FAILURE, str(path)], capture_output=True, text=True,
                          timeout=120, env=env, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert any(line.startswith("FAILED writing") for line in lines), lines
    kept = next(line for line in lines if line.startswith("KEPT GOING"))
    assert kept.endswith("True") and float(kept.split()[2]) < 30, kept  # no hang on the dead writer
    assert lines[-1] == "CLOSED"  # and the process exits (rerun's exit hook does not wait on it)
    assert len(read_episodes(read_recording(path, allow_incomplete=True))) >= 1  # what was written survives


@pytest.mark.slow
def test_kill_9_mid_execution_of_a_real_session(tmp_path: Path) -> None:
    from benchmarks.kill9 import check, run_child

    record = tmp_path / "session.rrd"
    result = run_child(record, episodes=3, seed=0, kill_after_s=None, kill_on_line="STEP execute 1", kill_delay_s=0.3)
    assert result["killed"] and result["doing"] == "STEP execute 1", result
    assert result["done_before_kill"] == 1
    checked = check(record, result["done_before_kill"])
    assert checked["complete"] is False and checked["read_episodes"] == 1, checked
    assert checked["verified"] is True and checked["recovered_episodes"] == 1, checked
    summary = subprocess.run([*PICK_CONSOLE, "replay", str(record), "--summary"], capture_output=True, text=True, timeout=60)
    assert summary.returncode == 0 and "incomplete" in summary.stdout and "#0 " in summary.stdout, summary


SESSION_WRITE_FAILURE = textwrap.dedent(
    """
    import resource, signal, sys
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    from console.session import Session, SessionConfig
    from tests.support.cells import crafted_world
    session = Session(SessionConfig(record_path=__import__("pathlib").Path(sys.argv[1])), cell=crafted_world())
    session.recorder.file_flush_timeout_s = 2.0
    messages = []
    session.subscribe(lambda event: messages.append(event.message))
    resource.setrlimit(resource.RLIMIT_FSIZE, (os_size := __import__("os").path.getsize(sys.argv[1]) + 1, os_size))
    session.detect("red cube")
    grasps = session.snapshot().grasps
    session.select_grasp(next(i for i, g in enumerate(grasps) if g.valid))
    outcome = session.execute()
    print("PICKED", outcome.success, flush=True)
    print("STATUS", [m for m in messages if m.startswith("Recording stopped")][:1], flush=True)
    session.close()
    print("CLOSED", flush=True)
    """
)


@pytest.mark.slow
def test_the_session_goes_on_when_its_recording_fails(tmp_path: Path) -> None:
    path = tmp_path / "session.rrd"
    env = dict(os.environ, PYTHONPATH=str(REPO), HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    # faulthandler: a crash in native code prints every thread's Python stack, not only its signal.
    done = subprocess.run([sys.executable, "-X", "faulthandler", "-c", SESSION_WRITE_FAILURE, str(path)],
                          capture_output=True, text=True, timeout=600, env=env, cwd=REPO)
    assert done.returncode == 0, (done.stdout[-1000:], done.stderr[-6000:])
    lines = done.stdout.splitlines()
    assert "PICKED True" in lines, lines
    status = next(line for line in lines if line.startswith("STATUS"))
    assert "Recording stopped" in status and "the session goes on" in status.lower(), status
    assert lines[-1] == "CLOSED"
