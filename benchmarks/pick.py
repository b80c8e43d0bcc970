"""Pick benchmark: grasp planners judged in physics, on the same seeded scenes.

    python -m benchmarks.pick --scenes 110 --seed 5000 --objects 1 --planner ours,heuristic,cgn \\
        --json benchmarks/results/pick-k1.json

For each of N seeded scenes with K graspable objects, every object is the target in turn. The
target's cloud is the ground-truth segmentation mask back-projected from the one RGB-D frame of the
scene (so only grasping is tested, not detection); the scene cloud is every other valid point of the
frame (the table and the other objects) with the fixtures (robot links, tray) masked out as the
console does (``SimWorld.fixture_boxes``). Each planner plans on the same clouds; its top-ranked
valid grasp becomes a plan (``make_pick_plan``, place point from ``SimWorld.place_position``) that
``SimWorld.execute`` runs in physics. The scene is rebuilt (``SimWorld.reset``, same seed, so the
same state) before every execution, so an earlier pick never changes a later one.

Scenes: with ``--objects 1`` scene i holds graspable catalog entry ``perm[i mod 110]`` (a seeded
permutation), so 110 scenes cover every graspable entry once; with K > 1 the scene builder draws K
graspable entries balanced over categories (``SceneSpec(seed, K, graspable_only=True)``).
Scene i uses seed ``S + i``.

Reported per planner: ``pick_success_rate`` (lifted, held through the carry, resting in the tray),
``grasp_success_rate`` (lifted and held after the lift), per-category rates, failures counted by
kind (``no_grasp``: the planner offered no valid grasp; ``plan_refused``: make_pick_plan refused it;
then the executor's ``FAILURE_KINDS``) and by phase, ``plan_ms_median`` / p90 (planner wall time per
object, reachability callbacks included), sim-seconds per pick. A planner that cannot run here (cgn
without ``cgn-pytorch`` installed) is reported as ``{"available": false, "reason": ...}``, never
with numbers.

``--plan-only`` times the planners alone (every target, 3 runs each, caches cleared, no physics)
and records the machine's load average with the medians: on a shared machine the load inflates
every wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from manipulation import GraspCandidate, PlanError, make_pick_plan
from core.frames import RGBDFrame
from core.pointcloud import depth_to_points
from sim import CATALOG, SceneSpec, SimWorld

from benchmarks._report import write_report

PLANNERS = ("ours", "heuristic", "cgn", "heuristic_checked", "cgn_checked")
MAX_SCENE_POINTS = 60_000


@dataclass
class PlanInput:
    """What every planner gets for one target (world frame unless stated)."""

    object_points: np.ndarray
    scene_points: np.ndarray  # everything else: table and other objects (no fixtures)
    table_height: float
    reachability: Callable[[np.ndarray], tuple[bool, str]]
    camera_position: np.ndarray
    cam_to_world: np.ndarray
    object_id: int


def frame_clouds(frame: RGBDFrame, fixture_boxes, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(points (N,3), segment id per point (-1 for table)) of the valid, non-fixture pixels."""
    pts, valid = depth_to_points(frame)
    for lo, hi in fixture_boxes:
        lo_b, hi_b = np.asarray(lo), np.asarray(hi)
        with np.errstate(invalid="ignore"):
            valid &= ~(np.all(pts >= lo_b, axis=-1) & np.all(pts <= hi_b, axis=-1))
    seg = frame.segmentation if frame.segmentation is not None else np.full(valid.shape, -1, np.int32)
    return pts[valid], seg[valid].astype(np.int64)


def plan_input(world: SimWorld, frame: RGBDFrame, points: np.ndarray, seg: np.ndarray, target: int,
               seed: int) -> PlanInput:
    obj = points[seg == target]
    rest = points[seg != target]
    if len(rest) > MAX_SCENE_POINTS:
        rng = np.random.default_rng(seed)
        rest = rest[np.sort(rng.choice(len(rest), MAX_SCENE_POINTS, replace=False))]
    return PlanInput(
        object_points=obj,
        scene_points=rest,
        table_height=world.table_height,
        reachability=world.reachability_check,
        camera_position=frame.cam_to_world[:3, 3].copy(),
        cam_to_world=frame.cam_to_world.copy(),
        object_id=target,
    )


# ----------------------------------------------------------------------------------------- planners
def _ours(inp: PlanInput) -> list[GraspCandidate]:
    from manipulation import plan_grasps

    return plan_grasps(inp.object_points, inp.scene_points, inp.table_height, reachability=inp.reachability,
                       object_id=inp.object_id, viewpoint=inp.camera_position)


def _heuristic(inp: PlanInput) -> list[GraspCandidate]:
    from baselines.heuristic_grasps import plan_heuristic_grasps

    return plan_heuristic_grasps(inp.object_points, inp.scene_points, inp.table_height, object_id=inp.object_id)


def _cgn(inp: PlanInput) -> list[GraspCandidate]:
    from baselines.contact_graspnet import plan_cgn_grasps

    return plan_cgn_grasps(inp.object_points, inp.scene_points, inp.table_height, cam_to_world=inp.cam_to_world,
                           object_id=inp.object_id)


def _checked(base: Callable[[PlanInput], list[GraspCandidate]]) -> Callable[[PlanInput], list[GraspCandidate]]:
    """A baseline's candidates, in the baseline's order, through our checks (refused ones dropped)."""

    def run(inp: PlanInput) -> list[GraspCandidate]:
        from manipulation import rescore

        out = []
        for g in base(inp):
            r = rescore(g.pose, inp.object_points, inp.scene_points, inp.table_height,
                        reachability=inp.reachability, object_id=inp.object_id, viewpoint=inp.camera_position)
            if r.valid:
                out.append(GraspCandidate(pose=g.pose, width=g.width, approach=g.approach, score=g.score,
                                          score_parts=g.score_parts, refusal=None, object_id=g.object_id))
        return out

    return run


PLANNER_FNS: dict[str, Callable[[PlanInput], list[GraspCandidate]]] = {
    "ours": _ours,
    "heuristic": _heuristic,
    "cgn": _cgn,
    "heuristic_checked": _checked(_heuristic),
    "cgn_checked": _checked(_cgn),
}


def choose(grasps: list[GraspCandidate], min_score: float) -> GraspCandidate | None:
    """The top-ranked grasp that may be executed (valid, and at or above the score threshold)."""
    for g in grasps:
        if g.valid and g.score >= min_score:
            return g
    return None


# ----------------------------------------------------------------------------------------- scenes
def scene_specs(n: int, seed: int, k: int) -> list[SceneSpec]:
    graspable = [e.name for e in CATALOG if e.graspable]
    if k == 1:
        perm = np.random.default_rng(seed).permutation(len(graspable))
        return [SceneSpec(seed=seed + i, entries=(graspable[int(perm[i % len(perm)])],)) for i in range(n)]
    return [SceneSpec(seed=seed + i, num_objects=k, graspable_only=True) for i in range(n)]


@dataclass
class Trial:
    scene_seed: int
    target: int
    entry: str
    category: str
    planner: str
    plan_ms: float
    n_candidates: int
    n_valid: int
    success: bool = False
    grasped: bool = False
    failure: str | None = None
    failed_phase: str | None = None
    reason: str = ""
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    grasp: str = ""
    extra: dict[str, float] = field(default_factory=dict)


def time_scene(spec: SceneSpec, planners: list[str], repeats: int = 3) -> list[dict]:
    """``--plan-only``: planner wall time per target (best of nothing: every repeat is kept, the
    planner's caches cleared before each), no execution."""
    from manipulation import grasps as _grasps

    rows: list[dict] = []
    world = SimWorld(spec, use_egl=False)
    try:
        frame = world.render()
        points, seg = frame_clouds(frame, world.fixture_boxes(), seed=spec.seed)
        for obj in list(world.objects):
            if not obj.entry.graspable:
                continue
            inp = plan_input(world, frame, points, seg, obj.object_id, spec.seed)
            if len(inp.object_points) == 0:
                continue
            for name in planners:
                for _ in range(repeats):
                    _grasps._CACHE.clear()
                    started = time.perf_counter()
                    grasps = PLANNER_FNS[name](inp)
                    rows.append({"planner": name, "entry": obj.entry.name, "category": obj.entry.category,
                                 "plan_ms": (time.perf_counter() - started) * 1000.0,
                                 "n_valid": sum(g.valid for g in grasps)})
    finally:
        world.close()
    return rows


def run_scene(spec: SceneSpec, planners: list[str], min_score: float) -> list[dict]:
    """Every target x planner of one scene; returns Trial dicts."""
    trials: list[dict] = []
    world = SimWorld(spec, use_egl=False)
    try:
        frame = world.render()
        points, seg = frame_clouds(frame, world.fixture_boxes(), seed=spec.seed)
        fresh = True
        for obj in list(world.objects):
            if not obj.entry.graspable:
                continue
            inp = plan_input(world, frame, points, seg, obj.object_id, spec.seed)
            for name in planners:
                trial = Trial(spec.seed, obj.object_id, obj.entry.name, obj.entry.category, name, 0.0, 0, 0)
                if len(inp.object_points) == 0:
                    trial.failure, trial.reason = "no_grasp", "target not visible"
                    trials.append(trial.__dict__)
                    continue
                started = time.perf_counter()
                try:
                    grasps = PLANNER_FNS[name](inp)
                    error = None
                except Exception as exc:  # noqa: BLE001 - a planner crash is a failed pick, reported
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
                    plan = make_pick_plan(best, world.place_position(), min_score=min_score)
                except PlanError as exc:
                    trial.failure, trial.reason = "plan_refused", str(exc)
                    trials.append(trial.__dict__)
                    continue
                t0 = time.perf_counter()
                out = world.execute_on_object(plan, obj.object_id)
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


def summarize(trials: list[dict], planner: str) -> dict[str, object]:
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.pick", description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=5000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=1, help="objects per scene (K)")
    parser.add_argument("--planner", default="ours,heuristic,cgn", help=f"comma-separated: {', '.join(PLANNERS)}")
    parser.add_argument("--min-score", type=float, default=0.3, help="score threshold for 'ours' style grasps")
    parser.add_argument("--workers", type=int, default=1, help="scenes run in this many processes")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--trials", action="store_true", help="include every trial in the JSON")
    parser.add_argument("--plan-only", action="store_true",
                        help="only time the planners (3 runs per target, caches cleared), no physics")
    args = parser.parse_args(argv)
    planners = [p.strip() for p in args.planner.split(",") if p.strip()]
    for p in planners:
        if p not in PLANNER_FNS:
            raise SystemExit(f"error: unknown planner {p!r} (available: {', '.join(PLANNERS)})")
    if args.plan_only:
        rows: list[dict] = []
        started = time.perf_counter()
        for s in scene_specs(args.scenes, args.seed, args.objects):
            rows.extend(time_scene(s, planners))
        out = {
            "command": "python -m benchmarks.pick " + " ".join(argv if argv is not None else sys.argv[1:]),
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
        print(json.dumps(out, indent=2))
        if args.json is not None:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(out, indent=2) + "\n")
        return 0
    unavailable: dict[str, str] = {}
    notes: dict[str, str] = {}
    if any(p.startswith("cgn") for p in planners):
        from baselines.contact_graspnet import CGN_VERSION, cgn_available

        ok, why = cgn_available()
        if ok:
            for p in planners:
                if p.startswith("cgn"):
                    notes[p] = f"cgn-pytorch {CGN_VERSION}, pure-torch stand-ins: {why}"
        else:
            print(f"[pick] cgn unavailable: {why}", file=sys.stderr, flush=True)
            for p in planners:
                if p.startswith("cgn"):
                    unavailable[p] = why
    runnable = [p for p in planners if p not in unavailable]
    specs = scene_specs(args.scenes, args.seed, args.objects)
    trials: list[dict] = []
    started = time.perf_counter()
    if args.workers > 1:
        with ProcessPoolExecutor(args.workers) as pool:
            futures = [pool.submit(run_scene, s, runnable, args.min_score) for s in specs]
            for i, f in enumerate(futures):
                trials.extend(f.result())
                print(f"[pick] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    else:
        for i, s in enumerate(specs):
            trials.extend(run_scene(s, runnable, args.min_score))
            print(f"[pick] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    payload: dict[str, object] = {
        "command": "python -m benchmarks.pick " + " ".join(argv if argv is not None else sys.argv[1:]),
        "scenes": args.scenes,
        "seed": args.seed,
        "objects": args.objects,
        "min_score": args.min_score,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "cpu_count": os.cpu_count(),
        "results": [
            {"planner": p, "available": False, "reason": unavailable[p]} if p in unavailable
            else {**summarize(trials, p), "available": True, **({"notes": notes[p]} if p in notes else {})}
            for p in planners
        ],
    }
    if args.trials:
        payload["trials"] = trials
    keys = ("planner", "available", "reason", "picks", "pick_success_rate", "grasp_success_rate", "plan_ms_median",
            "failures_by_kind")
    # stdout gets the headline numbers; the file gets everything (trials included).
    write_report({"results": [{k: r[k] for k in keys if k in r} for r in payload["results"]]}, None)  # type: ignore[index]
    write_report(payload, args.json, echo=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
