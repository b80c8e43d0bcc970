"""Pick success through the ROS 2 action against the console path, on the same seeded scenes.

For each seed: one ground-truth query (the first object's colour and category, e.g. "white cube") is
picked twice on a fresh copy of the same scene: through the headless console ``Session`` (Detect, the
best detection, the best valid grasp, Execute) and through ``pick-console ros-pick`` against a
``pick-console ros-sim`` process (the action takes the best detection and the best valid grasp too).
Both outcomes come from physics::

    .venv/bin/python -m benchmarks.ros_pick --scenes 8 --seed 100 --json benchmarks/results/ros-pick.json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

from benchmarks._report import write_report


def _query(world: Any) -> tuple[str, str]:
    entry = world.objects[0].entry
    return f"{entry.color} {entry.category}", entry.name


def run(args: argparse.Namespace) -> dict[str, Any]:
    from console.session import Session, SessionConfig, SessionError
    from ros import require_ros
    from ros.testing import RosProcess, ros_env

    require_ros()
    ros_env()
    load_before = [round(v, 2) for v in os.getloadavg()]
    work = Path(tempfile.mkdtemp(prefix="ros-pick-bench-"))
    rows: list[dict[str, Any]] = []
    session = Session(SessionConfig(seed=args.seed, num_objects=args.objects, graspable_only=True, record=False))
    try:
        for seed in range(args.seed, args.seed + args.scenes):
            session.new_scene(seed)
            query, name = _query(session.cell)
            started = time.perf_counter()
            console: dict[str, Any]
            try:
                result = session.detect(query)
                if not result.detections:
                    raise SessionError("no detection")
                session.select_detection(0)
                valid = [i for i, g in enumerate(session.grasps) if g.valid]
                if not valid:
                    raise SessionError("no valid grasp")
                session.select_grasp(valid[0])
                outcome = session.execute()
                console = {"success": outcome.success, "failure": outcome.failure, "target": outcome.target_label}
            except SessionError as exc:
                console = {"success": False, "failure": str(exc), "target": ""}
            console["wall_s"] = time.perf_counter() - started

            sim = RosProcess(
                ["ros-sim", "--seed", str(seed), "--objects", str(args.objects), "--graspable-only", "--threads", "1"],
                work / f"sim-{seed}.log",
            )
            try:
                sim.wait_for("ros-sim ready", 240)
                started = time.perf_counter()
                with RosProcess(["ros-pick", query, "--timeout", "300"], work / f"pick-{seed}.log") as client:
                    client.wait(360)
                    lines = [line for line in client.text().splitlines() if line.startswith("{")]
                action = json.loads(lines[-1]) if lines else {"success": False, "failure": "no result"}
                ros = {"success": bool(action.get("success")), "failure": action.get("failure"),
                       "target": action.get("target_label", ""), "status": action.get("status"),
                       "wall_s": time.perf_counter() - started}
            finally:
                sim.stop()
            rows.append({"seed": seed, "query": query, "object": name, "console": console, "ros_action": ros})
            print(json.dumps(rows[-1]), flush=True)
    finally:
        session.close()
    n = max(len(rows), 1)
    return {
        "benchmark": "ros_pick",
        "settings": {"scenes": args.scenes, "seed": args.seed, "objects": args.objects, "graspable_only": True},
        "console_success_rate": sum(r["console"]["success"] for r in rows) / n,
        "ros_action_success_rate": sum(r["ros_action"]["success"] for r in rows) / n,
        "same_outcome": sum(r["console"]["success"] == r["ros_action"]["success"] for r in rows),
        "scenes": rows,
        "load_average_before": load_before,
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--scenes", type=int, default=8)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    write_report(run(args), args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
