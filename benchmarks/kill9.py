"""Crash benchmark: kill -9 a scripted console session at random moments; every finished episode must come back.

    python -m benchmarks.kill9 --kills 20 --episodes 3 --seed 0 --json benchmarks/results/kill9.json

Each round starts a child process that runs a scripted operator session through the headless
``Session`` (the one the GUI drives), recording to its own ``.rrd``: a seeded scene, a query built
from the ground truth of a graspable object still on the table, Detect, the best valid grasp,
Execute, ``--episodes`` times. The child prints one line per step (``STEP detect 1``, ``STEP execute
1``, ``DONE 1`` after the episode's outcome is recorded). The parent sends SIGKILL at a moment drawn
uniformly over the child's run (the first round, run to the end, measures how long that is), then:

- reads the file the way ``pick-console replay --summary`` does (``read_recording(...,
  allow_incomplete=True)``): it must say the file is incomplete (or be complete) and hold at least
  every episode the child had printed ``DONE`` for;
- recovers it (``recordings.recovery.recover_recording``, what ``pick-console recover`` runs) and
  checks the copy with ``rerun rrd verify``; the copy must hold the same episodes.

Reported per round: the kill moment, what the child was doing (its last STEP line), episodes done
before the kill, episodes read, episodes in the recovered copy, verify result; overall: rounds where
every done episode was recovered. Nothing is asserted; the JSON records the load average.

``python -m benchmarks.kill9 child --record F --episodes N --seed S`` is the child.
"""

from __future__ import annotations

import argparse
import os
import random
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from benchmarks._report import write_report

CHILD_READY = "READY"


def child(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.kill9 child")
    parser.add_argument("--record", type=Path, required=True)
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=4)
    args = parser.parse_args(argv)

    import numpy as np

    from benchmarks.session_soak import target_queries
    from console.session import Session, SessionConfig, SessionError

    session = Session(SessionConfig(seed=args.seed, num_objects=args.objects, record_path=args.record, graspable_only=True))
    print(CHILD_READY, flush=True)
    rng = np.random.default_rng(args.seed)
    done = 0
    scene = 0
    while done < args.episodes:
        queries = target_queries(session, rng)
        if not queries:
            scene += 1
            print(f"STEP new-scene {done}", flush=True)
            session.new_scene(args.seed + scene)
            continue
        for query in queries:
            try:
                print(f"STEP detect {done}", flush=True)
                session.detect(query)
                valid = [i for i, g in enumerate(session.snapshot().grasps) if g.valid]
                if not valid:
                    continue
                session.select_grasp(valid[0])
                print(f"STEP execute {done}", flush=True)
                session.execute()
            except SessionError:
                continue
            print(f"DONE {done}", flush=True)
            done += 1
            break
        else:
            scene += 1
            print(f"STEP new-scene {done}", flush=True)
            session.new_scene(args.seed + scene)
    print("FINISHED", flush=True)
    session.close()
    return 0


def run_child(
    record: Path,
    episodes: int,
    seed: int,
    kill_after_s: float | None,
    *,
    kill_on_line: str | None = None,
    kill_delay_s: float = 0.0,
) -> dict[str, Any]:
    """One round: start the child, kill it after ``kill_after_s`` (None: let it finish), or
    ``kill_delay_s`` after it prints a line starting with ``kill_on_line``."""
    env = dict(os.environ, HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    started = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "benchmarks.kill9", "child", "--record", str(record), "--episodes", str(episodes),
         "--seed", str(seed)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env,
    )
    lines: list[tuple[float, str]] = []
    stdout = proc.stdout
    assert stdout is not None

    triggered = threading.Event()

    def read() -> None:
        for line in stdout:
            lines.append((time.monotonic() - started, line.strip()))
            if kill_on_line is not None and line.startswith(kill_on_line):
                triggered.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    killed_at = None
    if kill_on_line is not None:
        if triggered.wait(1800):
            time.sleep(kill_delay_s)
            killed_at = time.monotonic() - started
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=60)
    elif kill_after_s is None:
        proc.wait(timeout=1800)
    else:
        try:
            proc.wait(timeout=kill_after_s)
        except subprocess.TimeoutExpired:
            killed_at = time.monotonic() - started
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=60)
    reader.join(10)
    before = [text for _, text in lines]  # the child printed every line it wrote before it died
    steps = [text for text in before if text.startswith(("STEP", "DONE", "FINISHED"))]
    return {
        "kill_after_s": None if kill_after_s is None else round(kill_after_s, 2),
        "killed": killed_at is not None,
        "ready": CHILD_READY in before,
        "doing": steps[-1] if steps else ("starting" if CHILD_READY not in before else "idle"),
        "done_before_kill": sum(text.startswith("DONE") for text in before),
        "wall_s": round(time.monotonic() - started, 2),
        "returncode": proc.returncode,
        "ready_at_s": next((round(at, 2) for at, text in lines if text == CHILD_READY), None),
    }


def check(record: Path, done: int) -> dict[str, Any]:
    """What replay --summary and recover get out of the killed child's file."""
    from recordings import RecordingError, read_episodes, read_recording
    from recordings.recovery import RecoveryError, recover_recording

    result: dict[str, Any] = {"file_bytes": record.stat().st_size if record.exists() else None}
    if not record.exists() or record.stat().st_size == 0:
        result |= {"read_episodes": 0, "complete": None, "recovered_episodes": 0, "verified": None,
                   "note": "killed before the recording was written"}
        result["all_recovered"] = done == 0
        return result
    try:
        recording = read_recording(record, allow_incomplete=True)
        result |= {"complete": recording.complete, "read_episodes": len(read_episodes(recording))}
    except RecordingError as exc:
        result |= {"complete": None, "read_episodes": 0, "read_error": str(exc)}
    try:
        report = recover_recording(record, overwrite=True)
        result |= {
            "recovered": report.recovered,
            "verified": True,
            "recovered_episodes": len(read_episodes(read_recording(report.output))),
        }
    except (RecoveryError, RecordingError) as exc:
        result |= {"verified": False, "recovered_episodes": 0, "recover_error": str(exc)}
        if done == 0 and "no complete message" in str(exc):
            result["verified"] = None  # nothing was ever written: nothing to recover
    result["all_recovered"] = result["read_episodes"] >= done and result["recovered_episodes"] >= done
    return result


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "child":
        return child(argv[1:])
    parser = argparse.ArgumentParser(prog="python -m benchmarks.kill9", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--kills", type=int, default=20, help="rounds killed at a random moment (default 20)")
    parser.add_argument("--episodes", type=int, default=3, help="episodes the scripted session runs (default 3)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed and the kill moments' seed")
    parser.add_argument("--dir", type=Path, default=Path("runs/kill9"), help="where the recordings go")
    parser.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    args = parser.parse_args(argv)
    if args.kills < 1 or args.episodes < 1:
        parser.error("--kills and --episodes must be at least 1")
    args.dir.mkdir(parents=True, exist_ok=True)
    rng = random.Random(args.seed)
    load_before = os.getloadavg()

    calibration = run_child(args.dir / "full.rrd", args.episodes, args.seed, None)
    calibration |= check(args.dir / "full.rrd", calibration["done_before_kill"])
    total_s = calibration["wall_s"]
    print(f"full run: {total_s:.1f} s, {calibration['done_before_kill']} episodes", file=sys.stderr, flush=True)
    rounds: list[dict[str, Any]] = []
    index = 0
    while sum(r["killed"] for r in rounds) < args.kills and index < 3 * args.kills:
        index += 1  # a round whose child finished before its moment came is reported, and another drawn
        record = args.dir / f"kill-{index:02d}.rrd"
        for stale in (record, record.with_name(record.stem + ".recovered.rrd")):
            stale.unlink(missing_ok=True)
        moment = rng.uniform(0.0, total_s)
        result = run_child(record, args.episodes, args.seed, moment)
        result |= check(record, result["done_before_kill"])
        result["round"] = index
        rounds.append(result)
        print(
            f"round {index}: {'killed' if result['killed'] else 'NOT killed (finished first)'} at {moment:.1f} s "
            f"after {result['doing']}; done {result['done_before_kill']}, "
            f"read {result['read_episodes']}, recovered {result['recovered_episodes']}, verified {result['verified']}",
            file=sys.stderr, flush=True,
        )
    report = {
        "benchmark": "kill9",
        "kills_asked": args.kills,
        "episodes_per_run": args.episodes,
        "full_run_s": total_s,
        "full_run": calibration,
        "rounds": len(rounds),
        "rounds_killed": sum(r["killed"] for r in rounds),
        "rounds_all_recovered": sum(bool(r["all_recovered"]) for r in rounds),
        "killed_rounds_all_recovered": sum(bool(r["all_recovered"]) for r in rounds if r["killed"]),
        "rounds_killed_before_the_recording_existed": sum(r["killed"] and r["file_bytes"] is None for r in rounds),
        "rounds_killed_mid_execute": sum(r["killed"] and r["doing"].startswith("STEP execute") for r in rounds),
        "rounds_killed_mid_detect": sum(r["killed"] and r["doing"].startswith("STEP detect") for r in rounds),
        "rounds_killed_between_episodes": sum(r["killed"] and r["doing"].startswith("DONE") for r in rounds),
        "episodes_done_before_kills": sum(r["done_before_kill"] for r in rounds),
        "episodes_recovered": sum(min(r["recovered_episodes"], r["done_before_kill"]) for r in rounds),
        "verified_copies": sum(r["verified"] is True for r in rounds),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "per_round": rounds,
    }
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
