"""Replay: read a session's Rerun recording back and print its episodes.

Every console session records each step to a ``.rrd`` file; ``recordings`` reads it back without a viewer.

Features:

- ``recordings.read_recording``: the entity paths, timelines, row counts and text logs of a ``.rrd``;
- ``recordings.read_episodes``: each executed pick (query, object, grasp, outcome, timings) as a typed record;
- ``recordings.summarize_recording``: the human-readable summary that ``pick-console replay --summary`` prints;
- with no file given, one pick is first recorded with ``examples/00_headless_session.py`` into a
  temporary directory, so the example runs on its own.

Run::

    .venv/bin/python examples/01_replay.py runs/example.rrd [--verbose]
    .venv/bin/python examples/01_replay.py            # records one pick first

Prints ``episodes: N`` and one line per episode. To watch it in the Rerun viewer instead:
``pick-console replay FILE.rrd``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import tempfile
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")

HERE = Path(__file__).resolve().parent


def record_one_pick(path: Path, seed: int, query: str) -> None:
    """Run example 00 (one headless pick) with its recording going to ``path``."""
    spec = importlib.util.spec_from_file_location("headless_session_example", HERE / "00_headless_session.py")
    assert spec is not None and spec.loader is not None
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    example.main(["--seed", str(seed), "--query", query, "--record", str(path)])  # a failed pick is recorded too


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("recording", type=Path, nargs="?", help="a .rrd file (default: record one pick first)")
    parser.add_argument("--verbose", action="store_true", help="also list the entity paths, queries and events")
    parser.add_argument("--seed", type=int, default=0, help="with no file: the scene seed of the pick to record")
    parser.add_argument("--query", default="red cube", help="with no file: what the recorded pick asks for")
    args = parser.parse_args(argv)

    from recordings import RecordingError, read_episodes, read_recording, summarize_recording

    with tempfile.TemporaryDirectory(prefix="pick-console-replay-") as scratch:
        path: Path = args.recording
        if path is None:
            path = Path(scratch) / "session.rrd"
            print(f"no recording given: recording one pick ({args.query!r}, seed {args.seed}) to {path}")
            record_one_pick(path, args.seed, args.query)
        try:
            recording = read_recording(path)
        except RecordingError as exc:
            print(f"error: {exc}")
            return 2
        episodes = read_episodes(recording)
        print(
            f"recording: {path} ({recording.num_rows} rows, {len(recording.entity_paths)} entities, "
            f"timelines: {', '.join(sorted(recording.timelines))})"
        )
        print(f"episodes: {len(episodes)}")
        for episode in episodes:
            print(f"  {episode.line()}")
        if args.verbose:
            print(summarize_recording(recording, verbose=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
