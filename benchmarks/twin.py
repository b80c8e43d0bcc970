"""Twin benchmark: does the check before motion refuse bad motions and pass good ones, and how long
does a whole pick's motion take to plan, time and check?

    python -m benchmarks.twin --scenes 20 --seed 41000 --json benchmarks/results/twin.json

Scenes are the pick benchmark's K-object scenes (``benchmarks.pick.scene_specs``); every graspable
object is a target in turn, from its ground-truth mask, through the console's pick pipeline.

- **Valid**: the grasp planner's best valid grasp becomes a plan and goes through
  ``PickPipeline.plan_motion`` (plan, time, twin check), as the console runs it. ``valid_refused_rate``
  is the share the twin refused; ``valid_no_motion_rate`` the share for which no motion was found.
- **Bad**, made here for each target that has a valid grasp: motions planned blind (against only part
  of the cell, so the planner cannot avoid what it is not shown) and then checked by the pipeline's twin
  (``PickPipeline.check_motion``) against the whole cell and the observed scene:
  ``finger_in_neighbour`` (the grasp moved so a finger lands in the nearest other object),
  ``into_table`` (the grasp lowered into the table), ``place_on_tray_wall`` (the release moved onto a
  tray wall), ``path_through_neighbour`` (the free motion to the pre-grasp routed through the nearest
  other object), ``path_through_tray_wall`` (the carry routed through a tray wall).
  ``bad_refused_rate`` is the share refused.
- ``whole_pick_plan_ms_median``: ``plan_motion``'s wall time on the valid grasps, beside
  ``grasp_plan_ms_median`` (the grasp planner's, ``PickPipeline.plan``) on the same targets.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from benchmarks._report import write_report
from benchmarks.pick_trials import choose, ground_truth_targets, scene_specs
from core.cell import Fixture
from core.grasp import GraspCandidate, PickPlan
from core.trajectory import MotionSegment, PickMotion
from manipulation import DEFAULT_MIN_SCORE, GraspPlanner, PlanError
from manipulation.motion import CollisionScene, PickMotionError, PickMotionPlanner, RobotModel, time_path
from pipeline import GraspTarget, PickPipeline
from sim import SceneSpec, SimWorld

FloatArray = npt.NDArray[np.float64]

BAD_KINDS = ("finger_in_neighbour", "into_table", "place_on_tray_wall", "path_through_neighbour", "path_through_tray_wall")


@dataclass
class Case:
    scene_seed: int
    target: int
    kind: str
    """"valid" or one of BAD_KINDS."""
    refused: bool = False
    verdict: str = ""
    made: bool = True
    """False when the bad motion could not be made for this target (e.g. no other object near)."""
    motion_ms: float = 0.0
    grasp_plan_ms: float = 0.0


def _blind_planner(world: SimWorld, robot: RobotModel, without: tuple[str, ...]) -> PickMotionPlanner:
    fixtures = [f for f in world.fixtures() if not any(f.name.startswith(w) for w in without)]
    return PickMotionPlanner(robot, CollisionScene(robot, fixtures, table_height=world.table_height))


def _nearest_other(world: SimWorld, target: int) -> FloatArray | None:
    here = world.object_center(target)
    others = [world.object_center(o.object_id) for o in world.objects if o.object_id != target]
    if not others:
        return None
    return min(others, key=lambda c: float(np.linalg.norm(c[:2] - here[:2])))


def _with_segment(motion: PickMotion, index: int, waypoints: FloatArray, robot: RobotModel) -> PickMotion:
    old = motion.segments[index]
    trajectory = time_path(robot.arm.joint_names, waypoints, robot.max_velocity, robot.max_acceleration,
                           speed_scale=motion.speed_scale, position_limits=(robot.urdf_lower, robot.urdf_upper))
    segments = list(motion.segments)
    segments[index] = MotionSegment(old.phase, old.kind, trajectory, old.guarded, old.label)
    return replace(motion, segments=tuple(segments))


def _via(robot: RobotModel, start: FloatArray, point: FloatArray, rotation: FloatArray, end: FloatArray) -> FloatArray | None:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rotation, point
    at = robot.solve_ik_any(pose, [start, robot.home])
    if not at.ok:
        return None
    return np.vstack([start, at.positions, end])


def bad_motions(world: SimWorld, robot: RobotModel, plan: PickPlan, target: int, q_now: FloatArray
                ) -> dict[str, PickMotion | None]:
    """The crafted bad motions for one target's valid plan (None where one cannot be made)."""
    out: dict[str, PickMotion | None] = dict.fromkeys(BAD_KINDS)
    grasp = plan.grasp
    neighbour = _nearest_other(world, target)
    tray_walls = [f for f in world.fixtures() if f.name.startswith("tray/wall")]
    wall: Fixture = min(tray_walls, key=lambda f: float(np.linalg.norm(f.center[:2] - plan.place_position[:2])))

    def blind(p: PickPlan, without: tuple[str, ...]) -> PickMotion | None:
        try:
            return _blind_planner(world, robot, without).plan(p, q_now)
        except PickMotionError:
            return None

    if neighbour is not None:
        pose = grasp.pose.copy()
        # one finger (half the opening along the closing axis, +Y) on the neighbour's centre
        pose[:3, 3] = neighbour - pose[:3, 1] * (plan.open_width / 2.0)
        pose[2, 3] = float(neighbour[2])
        moved = GraspCandidate(pose=pose, width=grasp.width, approach=grasp.approach, score=grasp.score)
        out["finger_in_neighbour"] = blind(replace(plan, grasp=moved), ())
    low = grasp.pose.copy()
    low[2, 3] = world.table_height - 0.01
    out["into_table"] = blind(replace(plan, grasp=replace(grasp, pose=low)), ("table",))
    top = np.array([wall.center[0], wall.center[1], wall.hi[2] - 0.01])
    out["place_on_tray_wall"] = blind(replace(plan, place_position=top), ("tray",))
    base = blind(plan, ())
    if base is not None and neighbour is not None:
        seg = base.segments[0].trajectory
        via = _via(robot, seg.start, neighbour, grasp.pose[:3, :3], seg.end)
        out["path_through_neighbour"] = None if via is None else _with_segment(base, 0, via, robot)
    if base is not None:
        carry = next(i for i, s in enumerate(base.segments) if s.phase == "carry")
        seg = base.segments[carry].trajectory
        rotation = robot.gripper_pose(seg.end)[:3, :3]
        via = _via(robot, seg.start, np.array([wall.center[0], wall.center[1], wall.hi[2] - 0.02]), rotation, seg.end)
        out["path_through_tray_wall"] = None if via is None else _with_segment(base, carry, via, robot)
    return out


def run_scene(spec: SceneSpec, min_score: float, planner: GraspPlanner) -> list[dict]:
    world = SimWorld(spec, use_egl=False)
    cases: list[dict] = []
    try:
        pipeline = PickPipeline(world, planner=planner)
        robot = RobotModel(world.describe_arm())
        frame = world.render()
        targets: dict[int, GraspTarget] = ground_truth_targets(pipeline, world, frame, spec.seed)
        q_now = world.joint_positions()[:7]
        for object_id, target in targets.items():
            if len(target.object_points) == 0:
                continue
            grasps = pipeline.plan(frame, target, object_id=object_id)
            best = choose(grasps.candidates, min_score)
            if best is None:
                continue
            try:
                plan = pipeline.make_plan(best, min_score=min_score)
            except PlanError:
                continue
            check = pipeline.plan_motion(plan, target)
            cases.append(Case(spec.seed, object_id, "valid", not check.ok, check.reason if not check.ok else "clear",
                              motion_ms=check.timings_ms.get("total", 0.0), grasp_plan_ms=grasps.plan_ms).__dict__
                         | {"refusal_kind": check.kind})
            for kind, motion in bad_motions(world, robot, plan, object_id, q_now).items():
                if motion is None:
                    cases.append(Case(spec.seed, object_id, kind, made=False).__dict__)
                    continue
                verdict = pipeline.check_motion(motion, target, gripper_width_m=plan.open_width)
                cases.append(Case(spec.seed, object_id, kind, not verdict.ok, verdict.reason).__dict__)
        pipeline.close()
    finally:
        world.close()
    return cases


def summarize(cases: list[dict]) -> dict[str, object]:
    valid = [c for c in cases if c["kind"] == "valid"]
    bad = [c for c in cases if c["kind"] != "valid" and c["made"]]
    no_motion = [c for c in valid if c.get("refusal_kind") == "no_motion"]
    twin_refused = [c for c in valid if c.get("refusal_kind") == "refused_by_check"]

    def rate(xs: list[dict], of: list[dict]) -> float | None:
        return None if not of else len(xs) / len(of)

    by_kind = {
        kind: {"made": len(made), "refused": sum(c["refused"] for c in made),
               "refused_rate": rate([c for c in made if c["refused"]], made)}
        for kind in BAD_KINDS
        for made in [[c for c in bad if c["kind"] == kind]]
    }
    return {
        "valid_grasps": len(valid),
        "valid_refused_rate": rate(twin_refused, valid),
        "valid_no_motion_rate": rate(no_motion, valid),
        "valid_refusals": Counter(c["verdict"] for c in valid if c["refused"]).most_common(8),
        "bad_motions": len(bad),
        "bad_refused_rate": rate([c for c in bad if c["refused"]], bad),
        "bad_by_kind": by_kind,
        "bad_passed": [f"{c['kind']} (seed {c['scene_seed']}, object {c['target']})" for c in bad if not c["refused"]][:20],
        "whole_pick_plan_ms_median": float(np.median([c["motion_ms"] for c in valid])) if valid else None,
        "whole_pick_plan_ms_p90": float(np.percentile([c["motion_ms"] for c in valid], 90)) if valid else None,
        "grasp_plan_ms_median": float(np.median([c["grasp_plan_ms"] for c in valid])) if valid else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.twin", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20, help="seeded scenes (default 20)")
    parser.add_argument("--seed", type=int, default=41000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=6, help="objects per scene (default 6)")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE)
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    parser.add_argument("--cases", action="store_true", help="include every case in the JSON")
    args = parser.parse_args(argv)
    if args.scenes < 1 or args.objects < 1:
        parser.error("--scenes and --objects must be at least 1")
    command = "python -m benchmarks.twin " + " ".join(argv if argv is not None else sys.argv[1:])
    planner = GraspPlanner()
    cases: list[dict] = []
    started = time.perf_counter()
    specs = scene_specs(args.scenes, args.seed, args.objects)
    for i, spec in enumerate(specs):
        cases.extend(run_scene(spec, args.min_score, planner))
        print(f"[twin] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    payload: dict[str, object] = {
        "command": command,
        "scenes": args.scenes,
        "seed": args.seed,
        "objects": args.objects,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "cpu_count": os.cpu_count(),
        "load_average_1min": os.getloadavg()[0],
        **summarize(cases),
    }
    if args.cases:
        payload["cases"] = cases
    write_report(payload, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
