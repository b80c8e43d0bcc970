"""Pick benchmark: grasp planners judged in physics, on the same seeded scenes.

    python -m benchmarks.pick --scenes 110 --seed 5000 --objects 1 --planner ours,heuristic,cgn \\
        --json benchmarks/results/pick-k1.json

For each of N seeded scenes with K graspable objects, every object is the target in turn, through
the console's pick pipeline (``pipeline.PickPipeline`` over the ``SimWorld`` cell, no detector).
The target is the object's ground-truth segmentation mask in the one RGB-D frame of the scene (so
only grasping is tested, not detection): ``PickPipeline.target_from_mask`` back-projects it, and the
scene cloud is every other valid point of the frame (the table and the other objects) with the
fixtures (robot links, tray) masked out as the console does, thinned to ``MAX_SCENE_POINTS``. Every
planner gets those same clouds: ours through ``PickPipeline.plan`` (the camera as viewpoint, the
cell's reachability), the baselines directly, their ``_checked`` variants through
``PickPipeline.rescore``. The top-ranked valid grasp becomes a plan (``PickPipeline.make_plan``:
``make_pick_plan`` with the cell's next place position) that ``PickPipeline.execute`` runs on the
target's mask (``SimWorld.execute`` judges, in physics, the object under it). The scene is rebuilt
(``SimWorld.reset``, same seed, so the same state) before every execution but the first, so an
earlier pick never changes a later one; every target's clouds come from the first frame.

Scenes: with ``--objects 1`` scene i holds graspable catalog entry ``perm[i mod 110]`` (a seeded
permutation), so 110 scenes cover every graspable entry once; with K > 1 the scene builder draws K
graspable entries balanced over categories (``SceneSpec(seed, K, graspable_only=True)``).
Scene i uses seed ``S + i``.

Reported per planner: ``pick_success_rate`` (lifted, held through the carry, resting in the tray),
``grasp_success_rate`` (lifted and held after the lift), per-category rates, failures counted by
kind (``TrialFailure``: ``no_grasp``, the planner offered no valid grasp; ``plan_refused``,
make_pick_plan refused it; then the cell's ``FAILURE_KINDS``) and by phase, ``plan_ms_median`` / p90 (planner wall time per
object, reachability callbacks included), sim-seconds per pick. A planner that cannot run here (cgn
without ``cgn-pytorch`` installed) is reported as ``{"available": false, "reason": ...}``, never
with numbers.

The planners and what they cache belong to one ``Planners`` object per process (with ``--workers``,
one per scene).

``--plan-only`` times the planners alone (every target, 3 runs each, caches cleared, no physics)
and records the machine's load average with the medians: on a shared machine the load inflates
every wall time.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter, defaultdict
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import cast

import numpy as np
import numpy.typing as npt

from baselines.contact_graspnet import CGN_VERSION
from benchmarks._report import write_report
from benchmarks.pick_trials import (
    PLANNER_FNS,
    PLANNERS,
    PlannerName,
    Planners,
    PlanRequest,
    Trial,
    TrialFailure,
    choose,
    ground_truth_targets,
    scene_specs,
)
from manipulation import DEFAULT_MIN_SCORE, PlanError
from sim import SceneSpec, SimWorld
from sim.camera import CameraConfig

FloatArray = npt.NDArray[np.float64]

__all__ = ["PLANNERS", "PlannerName", "Planners", "Trial", "TrialFailure", "choose", "ground_truth_targets",
           "main", "run_scene", "scene_specs", "summarize"]


def time_scene(spec: SceneSpec, planners: list[PlannerName], kit: Planners | None = None,
               repeats: int = 3) -> list[dict]:
    """``--plan-only``: planner wall time per target (every repeat kept, our planner's context cache
    cleared before each), no execution."""
    kit = kit if kit is not None else Planners()
    rows: list[dict] = []
    world = SimWorld(spec, use_egl=False)
    try:
        pipeline = kit.pipeline(world)
        frame = world.render()
        targets = ground_truth_targets(pipeline, world, frame, spec.seed)
        for obj in list(world.objects):
            target = targets.get(obj.object_id)
            if target is None or len(target.object_points) == 0:
                continue
            req = PlanRequest(kit, pipeline, frame, target, obj.object_id)
            for name in planners:
                for _ in range(repeats):
                    kit.grasp_planner.clear_cache()
                    started = time.perf_counter()
                    grasps = PLANNER_FNS[name](req)
                    rows.append({"planner": name, "entry": obj.entry.name, "category": obj.entry.category,
                                 "plan_ms": (time.perf_counter() - started) * 1000.0,
                                 "n_valid": sum(g.valid for g in grasps)})
    finally:
        world.close()
    return rows


def run_scene(spec: SceneSpec, planners: list[PlannerName], min_score: float, kit: Planners | None = None, *,
              camera: CameraConfig | None = None, reported_camera_pose: FloatArray | None = None) -> list[dict]:
    """Every target x planner of one scene; returns Trial dicts. camera: where the sim's camera is
    (default: the cell's); reported_camera_pose: the pose its frames carry instead of the truth (what
    perception believes, e.g. a calibration's answer; default: the truth).

    Every target's clouds come from the first frame, before anything moves. Before each execution
    but the first the scene is rebuilt (``SimWorld.reset``: same seed, same state), then the plan is
    made (place position from the cell) and run through the pipeline on the target's mask
    (``SimWorld.execute`` judges the object under it).
    """
    kit = kit if kit is not None else Planners()
    trials: list[dict] = []
    world = SimWorld(spec, camera=camera, use_egl=False, reported_camera_pose=reported_camera_pose)
    try:
        pipeline = kit.pipeline(world)
        frame = world.render()
        targets = ground_truth_targets(pipeline, world, frame, spec.seed)
        fresh = True
        for obj in list(world.objects):
            target = targets.get(obj.object_id)
            if target is None:
                continue
            req = PlanRequest(kit, pipeline, frame, target, obj.object_id)
            for name in planners:
                trial = Trial(spec.seed, obj.object_id, obj.entry.name, obj.entry.category, name, 0.0, 0, 0)
                if len(target.object_points) == 0:
                    trial.failure, trial.reason = "no_grasp", "target not visible"
                    trials.append(trial.__dict__)
                    continue
                started = time.perf_counter()
                try:
                    grasps = PLANNER_FNS[name](req)
                    error = None
                except Exception as exc:  # a planner crash is a failed pick, reported with its reason
                    grasps, error = [], f"{type(exc).__name__}: {exc}"
                trial.plan_ms = (time.perf_counter() - started) * 1000.0
                trial.n_candidates = len(grasps)
                trial.n_valid = sum(g.valid for g in grasps)
                best = choose(grasps, min_score)
                if best is None:
                    trial.failure = "no_grasp"
                    trial.reason = error or (grasps[0].refusal if grasps else "no candidates") or "below threshold"
                    trials.append(trial.__dict__)
                    continue
                trial.grasp = best.summary()
                if not fresh:
                    world.reset()
                fresh = False
                try:
                    plan = pipeline.make_plan(best, min_score=min_score)
                except PlanError as exc:
                    trial.failure, trial.reason = "plan_refused", str(exc)
                    trials.append(trial.__dict__)
                    continue
                t0 = time.perf_counter()
                check = pipeline.plan_motion(plan, target)
                trial.motion_ms = check.timings_ms.get("total", 0.0)
                trial.motion = "clear" if check.ok else f"{check.kind}: {check.reason}"
                out = pipeline.execute(plan, target, check=check)
                trial.wall_seconds = time.perf_counter() - t0
                trial.success, trial.grasped = bool(out.success), bool(out.grasped)
                trial.failure = None if out.success else (out.failure or "unknown")
                trial.failed_phase, trial.reason = out.failed_phase, out.reason
                trial.sim_seconds = float(out.sim_seconds)
                trials.append(trial.__dict__)
    finally:
        world.close()
    return trials


def _rate(xs: list[bool]) -> float | None:
    return float(np.mean(xs)) if xs else None


def summarize(trials: list[dict], planner: PlannerName) -> dict[str, object]:
    ts = [t for t in trials if t["planner"] == planner]
    by_cat: dict[str, list[dict]] = defaultdict(list)
    for t in ts:
        by_cat[t["category"]].append(t)
    plan_ms = [t["plan_ms"] for t in ts if t["plan_ms"] > 0]
    executed = [t for t in ts if t["sim_seconds"] > 0]
    return {
        "planner": planner,
        "picks": len(ts),
        "pick_success_rate": _rate([t["success"] for t in ts]),
        "grasp_success_rate": _rate([t["grasped"] for t in ts]),
        "per_category": {
            c: {"picks": len(v), "pick_success_rate": _rate([t["success"] for t in v]),
                "grasp_success_rate": _rate([t["grasped"] for t in v])}
            for c, v in sorted(by_cat.items())
        },
        "failures_by_kind": dict(Counter(t["failure"] for t in ts if t["failure"])),
        "failures_by_phase": dict(Counter(t["failed_phase"] or "planning" for t in ts if not t["success"])),
        "plan_ms_median": float(np.median(plan_ms)) if plan_ms else None,
        "plan_ms_p90": float(np.percentile(plan_ms, 90)) if plan_ms else None,
        "sim_seconds_per_pick": float(np.mean([t["sim_seconds"] for t in executed])) if executed else None,
        "wall_seconds_per_execution": float(np.mean([t["wall_seconds"] for t in executed])) if executed else None,
    }


def parse_planners(text: str) -> list[PlannerName]:
    """'ours,heuristic' -> the planner names, in order; SystemExit naming the available ones otherwise."""
    names = [p.strip() for p in text.split(",") if p.strip()]
    for name in names:
        if name not in PLANNERS:
            raise SystemExit(f"error: unknown planner {name!r} (available: {', '.join(PLANNERS)})")
    return cast("list[PlannerName]", names)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.pick", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=5000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=1, help="objects per scene (K)")
    parser.add_argument("--planner", default="ours,heuristic,cgn", help=f"comma-separated: {', '.join(PLANNERS)}")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE,
                        help="score threshold for 'ours' style grasps")
    parser.add_argument("--workers", type=int, default=1,
                        help="scenes run in this many processes (each scene then holds planners of its own)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--trials", action="store_true", help="include every trial in the JSON")
    parser.add_argument("--plan-only", action="store_true",
                        help="only time the planners (3 runs per target, caches cleared), no physics")
    parser.add_argument("--cell", choices=("sim", "ros", "both"), default="sim",
                        help="where the arm runs: 'sim' in this process (default); 'ros' a ros-sim process per pick, "
                             "driven through FollowJointTrajectory and GripperCommand (planner 'ours' only; needs the "
                             "ros extra); 'both' each target on both paths, compared")
    args = parser.parse_args(argv)
    if args.cell != "sim" and (args.planner.split(",") != ["ours"] or args.plan_only or args.workers > 1):
        parser.error("--cell ros/both runs planner 'ours' only, one worker, with physics")
    command = "python -m benchmarks.pick " + " ".join(argv if argv is not None else sys.argv[1:])
    planners = parse_planners(args.planner)
    kit = Planners()
    if args.plan_only:
        rows: list[dict] = []
        started = time.perf_counter()
        for s in scene_specs(args.scenes, args.seed, args.objects):
            rows.extend(time_scene(s, planners, kit))
        timing = {
            "command": command,
            "wall_seconds": round(time.perf_counter() - started, 1),
            "cpu_count": os.cpu_count(),
            "load_average_1min": os.getloadavg()[0],
            "results": [
                {"planner": p, "plans": len(ms), "plan_ms_median": float(np.median(ms)),
                 "plan_ms_p90": float(np.percentile(ms, 90)), "plan_ms_min": float(np.min(ms))}
                for p in planners
                for ms in [[r["plan_ms"] for r in rows if r["planner"] == p]] if ms
            ],
        }
        write_report(timing, args.json)
        return 0
    unavailable: dict[PlannerName, str] = {}
    notes: dict[PlannerName, str] = {}
    if any(p.startswith("cgn") for p in planners):
        ok, why = kit.cgn.available()
        if not ok:
            print(f"[pick] cgn unavailable: {why}", file=sys.stderr, flush=True)
        for p in planners:
            if p.startswith("cgn"):
                if ok:
                    notes[p] = f"cgn-pytorch {CGN_VERSION}, pure-torch stand-ins: {why}"
                else:
                    unavailable[p] = why
    runnable: list[PlannerName] = [p for p in planners if p not in unavailable]
    specs = scene_specs(args.scenes, args.seed, args.objects)
    load_start = [round(v, 2) for v in os.getloadavg()]
    trials: list[dict] = []
    ros_trials: list[dict] = []
    started = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            futures = [pool.submit(run_scene, s, runnable, args.min_score) for s in specs]
            for i, f in enumerate(futures):
                trials.extend(f.result())
                print(f"[pick] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    else:
        for i, s in enumerate(specs):
            if args.cell in ("sim", "both"):
                trials.extend(run_scene(s, runnable, args.min_score, kit))
            if args.cell in ("ros", "both"):
                from benchmarks.pick_ros import run_scene_ros

                ros_trials.extend(run_scene_ros(s, args.min_score, kit))
            print(f"[pick] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    if args.cell == "ros":
        trials, ros_trials = ros_trials, []
    results: list[dict[str, object]] = [
        {"planner": p, "available": False, "reason": unavailable[p]} if p in unavailable
        else {**summarize(trials, p), "available": True, **({"notes": notes[p]} if p in notes else {})}
        for p in planners
    ]
    payload: dict[str, object] = {
        "command": command,
        "scenes": args.scenes,
        "seed": args.seed,
        "objects": args.objects,
        "min_score": args.min_score,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "cpu_count": os.cpu_count(),
        "load_average_start": load_start,
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
        "results": results,
    }
    if args.cell != "sim":
        from benchmarks.pick_ros import agreement, pair_differences

        ros = ros_trials or trials
        ros_result: dict[str, object] = {**summarize(ros, "ours"), "cell": "ros", "available": True, **agreement(ros)}
        payload["cell"] = args.cell
        if args.cell == "both":
            ros_result["differs_from_sim"] = pair_differences(trials, ros_trials)
            results[0]["cell"] = "sim"
            results.append(ros_result)
        else:
            results[0] = ros_result
    if args.trials:
        payload["trials"] = trials + ros_trials
    keys = ("planner", "cell", "available", "reason", "picks", "pick_success_rate", "grasp_success_rate",
            "plan_ms_median", "failures_by_kind", "sensed_vs_physics_agreement")
    # stdout gets the headline numbers; the file gets everything (trials included).
    write_report({"results": [{k: r[k] for k in keys if k in r} for r in results]}, None)
    write_report(payload, args.json, echo=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
