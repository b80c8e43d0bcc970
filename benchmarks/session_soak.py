"""Soak benchmark: a scripted operator session of many episodes keeps memory flat and records all of them.

    python -m benchmarks.session_soak --episodes 20 --seed 0 --json benchmarks/results/session-soak.json

The script is what an operator does, through the same headless ``Session`` the GUI drives: a fresh
seeded scene every other episode (``new_scene``), a query built from the ground truth of a graspable
object still on the table ("red cube"), Detect, the best valid grasp, Execute; when the detection or
its grasps give nothing to execute, the next object is tried (listed under ``skipped``). The session records to
one ``.rrd`` as usual; at the end the file is read back with ``recordings.read_episodes``.

Reported: ``pick_success_rate`` (episodes whose pick succeeded, judged from physics, over episodes
executed: the console path's pick rate, detection and the console's grasp choice included),
resident memory (RSS, from /proc) after every episode, ``rss_growth_mb`` = last minus
the RSS after the first episode (which includes one-off warm-up: model weights, kernels, the EGL
context), the least-squares slope per episode, episodes executed / succeeded / found in the
recording, and per episode the query, the chosen grasp, the outcome and the wall time. Nothing is
asserted here; the numbers are printed as JSON.
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from benchmarks._report import write_report
from sim import SimWorld

if TYPE_CHECKING:
    from console.session import Session


def rss_mb() -> float:
    """Resident set size of this process in MiB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def target_queries(session: Session, rng: np.random.Generator) -> list[str]:
    """'colour category' of each graspable object still on the table (not in the tray), shuffled:
    the script tries them in turn, as an operator picks another object when one has no valid grasp.
    (The ground truth comes from the sim: this script runs on a ``SimWorld`` cell.)"""
    world = session.cell
    if not isinstance(world, SimWorld):
        raise TypeError(f"the soak script reads the sim's ground truth: its cell must be a SimWorld, not {type(world).__name__}")
    tray = world.tray
    on_table = [
        f"{o.entry.color} {o.entry.category}"
        for o in world.refresh_objects()
        if o.entry.graspable and not tray.contains_xy(o.pose[:3, 3])
    ]
    return [on_table[i] for i in rng.permutation(len(on_table))]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.session_soak",
                                     description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--episodes", type=int, default=20, help="picks to execute (default 20)")
    parser.add_argument("--seed", type=int, default=0, help="first scene seed; scene k uses seed + k")
    parser.add_argument("--objects", type=int, default=6, help="objects per scene")
    parser.add_argument("--model", default=None, help="encoder (default: the console's default)")
    parser.add_argument("--record", type=Path, default=Path("runs/session-soak.rrd"), help="recording to write")
    parser.add_argument("--no-record", action="store_true", help="run without a recording (to tell the recorder's memory from the rest)")
    parser.add_argument("--json", type=Path, default=None, help="also write the JSON here")
    parser.add_argument("--no-arena-limit", action="store_true", help="leave glibc's malloc arenas uncapped (the console caps them)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error("--episodes must be at least 1")

    from console._memory import limit_malloc_arenas
    from console.session import Session, SessionConfig, SessionError

    arenas_capped = False if args.no_arena_limit else limit_malloc_arenas()
    from recordings import read_episodes

    config = SessionConfig(seed=args.seed, num_objects=args.objects, record_path=args.record, record=not args.no_record)
    if args.model is not None:
        config.model = args.model
    rng = np.random.default_rng(args.seed)
    session = Session(config)
    scene = 0
    rss: list[float] = []
    walls: list[float] = []
    outcomes: list[dict[str, object]] = []
    try:
        for episode in range(args.episodes):
            started = time.perf_counter()
            if episode % 2 == 0 and episode > 0:
                scene += 1
                session.new_scene(args.seed + scene)
            queries = target_queries(session, rng)
            if not queries:
                scene += 1
                session.new_scene(args.seed + scene)
                queries = target_queries(session, rng)
            record: dict[str, object] = {"episode": episode, "scene_seed": args.seed + scene}
            skipped: list[str] = []
            for query in queries:
                try:
                    session.detect(query)
                    valid = [i for i, g in enumerate(session.grasps) if g.valid]
                    if not valid:
                        raise SessionError("no valid grasp")
                except SessionError as exc:
                    skipped.append(f"{query}: {exc}")
                    continue
                grasp = session.select_grasp(valid[0])
                outcome = session.execute()
                record |= {"query": query, "executed": True, "success": bool(outcome.success), "reason": outcome.reason,
                           "grasp": grasp.summary(), "valid_grasps": len(valid)}
                break
            else:
                record |= {"query": None, "executed": False, "success": False, "reason": "no object with a valid grasp"}
            record["skipped"] = skipped
            gc.collect()
            rss.append(rss_mb())
            walls.append(time.perf_counter() - started)
            record |= {"rss_mb": round(rss[-1], 1), "wall_s": round(walls[-1], 2)}
            outcomes.append(record)
            print(json.dumps(record), file=sys.stderr, flush=True)
    finally:
        session.close()

    recorded = [] if args.no_record else read_episodes(args.record)
    executed = sum(bool(o["executed"]) for o in outcomes)
    succeeded = sum(bool(o["success"]) for o in outcomes)
    slope = float(np.polyfit(np.arange(len(rss)), rss, 1)[0]) if len(rss) > 1 else 0.0
    report = {
        "benchmark": "session_soak",
        "episodes_requested": args.episodes,
        "episodes_executed": executed,
        "episodes_succeeded": succeeded,
        "pick_success_rate": round(succeeded / executed, 4) if executed else None,
        "episodes_in_recording": len(recorded),
        "recording_matches": [e.query for e in recorded] == [o["query"] for o in outcomes if o["executed"]],
        "rss_mb_after_first": round(rss[0], 1),
        "rss_mb_last": round(rss[-1], 1),
        "rss_mb_max": round(max(rss), 1),
        "rss_growth_mb": round(rss[-1] - rss[0], 1),
        "rss_slope_mb_per_episode": round(slope, 2),
        "wall_s_median": round(float(np.median(walls)), 2),
        "recording": str(args.record),
        "recording_mb": None if args.no_record else round(args.record.stat().st_size / 2**20, 1),
        "model": session.detector.backend,
        "malloc_arenas_capped": arenas_capped,
        "per_episode": outcomes,
    }
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
