"""Outcome benchmark: does the sensed judgement of a pick (``pipeline.sensed``) agree with physics?

    python -m benchmarks.outcome --scenes 30 --seed 21000 --objects 1 --json benchmarks/results/outcome-k1.json
    python -m benchmarks.outcome --scenes 30 --seed 23000 --objects 1 --grasp-offset-m 0.04 \
        --json benchmarks/results/outcome-k1-offset.json

A hardware cell has no ground truth: ``pipeline.execute_sensed`` judges a pick from the finger joints
and a second camera frame. Here the sim's world is the camera, the layout and the arm of a
``pipeline.ComposedCell``, so every pick runs through the console's own pipeline
(``PickPipeline.plan`` -> ``make_plan`` -> ``plan_motion`` -> ``execute``) and is judged by the sensed
rules, while the same pick is judged by physics from the sim's ground truth.

Scenes, targets and grasps are those of ``benchmarks.pick`` (imported, not copied): ``scene_specs``
(scene i has seed S + i; K = 1 walks a seeded permutation of the graspable catalog), every graspable
object of a scene is the target in turn, from its ground-truth mask in the scene's first frame
(``ground_truth_targets``: no detector, so only the judgement is tested), the top valid grasp of our
planner (``choose``), the scene rebuilt (``SimWorld.reset``) before every pick but the first.

Physics' judgement of the same pick: ``success`` when the target rests in the tray afterwards (its AABB
centre inside the tray's footprint less 1 cm, its bottom below the rim, its top below rim + 15 cm: the
rule of ``sim.executor``), read from the sim's ground truth once the pick is over; ``grasped`` when, at
the last step report of the lift (after its settle hold), the target has risen by more than half the
lift height and its centre is within 8 cm of the gripper (``sim.executor``'s rule less its finger
contacts, which need pybullet); ``held`` when at the last step report of the carry the target is still
off the table and its distance to the gripper changed by less than 3 cm since the lift (it moved with
the hand). Success is compared exactly; the grasp and the hold only for picks that got that far (a
pick the sensors ended at the grasp, ``nothing_grasped``, has no lift for physics to judge). Picks
whose motion was refused before moving (no grasp, no motion, the twin's refusal) are counted but left
out of the agreement, since no judgement was made.

Planned grasps nearly always succeed, which tests only the success rule; ``--grasp-offset-m D`` moves
every chosen grasp by a seeded random horizontal offset of up to D, so that many picks close on
nothing, slip or take a neighbour, and the failure rules are judged against physics too.

Reported: per-pick rows, ``agreement`` (share of executed picks where sensed success equals physics
success), ``confusion`` (both succeeded, both failed, sensed only, physics only), the same for the grasp
and the hold where both were judged, failures by kind, sim seconds and wall seconds per pick, load.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from benchmarks._report import write_report
from benchmarks.pick_trials import choose, ground_truth_targets, scene_specs
from core.cell import ExecutionStep
from manipulation import DEFAULT_MIN_SCORE, GraspPlanner, PlanError
from pipeline import ComposedCell, PickPipeline, SensedConfig
from sim import SceneSpec, SimWorld

HELD_DISTANCE_M = 0.08
"""Grasped: after the lift the target's centre is this close to the gripper (``sim.executor``'s rule)."""
LIFTED_M = 0.02
MOVED_WITH_HAND_M = 0.03
"""Held after the carry: the target is still off the table (risen by more than LIFTED_M) and its distance
to the gripper changed by less than MOVED_WITH_HAND_M since the lift (it moved with the hand; a long
object held near one end sits farther from the gripper than HELD_DISTANCE_M and is still held)."""


@dataclass
class Pick:
    scene_seed: int
    target: int
    entry: str
    executed: bool = False
    sensed_success: bool = False
    sensed_failure: str | None = None
    sensed_phase: str | None = None
    sensed_grasped: bool = False
    sensed_held: bool = False
    reason: str = ""
    physics_success: bool = False
    physics_grasped: bool | None = None
    """Risen and near the hand after the lift; None when the pick ended before the lift."""
    physics_held: bool | None = None
    """Still near the hand and up after the carry; None when the pick ended before."""
    sensed_widths_mm: dict[str, float] = field(default_factory=dict)
    """The fingers' opening the arm reported at the end of the grasp, the lift and the carry."""
    grasp_offset_m: float = 0.0
    """How far the grasp was moved off the planner's (``--grasp-offset-m``)."""
    refused: str = ""
    """Why the pick never reached the arm (no grasp, plan refused, no motion, the twin)."""
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0


def in_tray(world: SimWorld, object_id: int) -> bool:
    """Physics: the object rests in the tray (``sim.executor``'s rule)."""
    lo, hi = world.object_aabb(object_id)
    tray = world.tray
    return bool(tray.contains_xy((lo + hi) / 2.0, margin=0.01) and lo[2] < tray.top_z and hi[2] < tray.top_z + 0.15)


def run_scene(spec: SceneSpec, planner: GraspPlanner, min_score: float, config: SensedConfig | None = None,
              grasp_offset_m: float = 0.0) -> list[Pick]:
    """Every graspable object of one scene picked in turn (the scene rebuilt before each but the first).
    grasp_offset_m: move each chosen grasp by a seeded random horizontal offset of up to this length."""
    picks: list[Pick] = []
    world = SimWorld(spec, use_egl=False)
    try:
        cell = ComposedCell(world, world, world, config=config)
        pipeline = PickPipeline(cell, planner=planner)
        frame = cell.capture()
        targets = ground_truth_targets(pipeline, world, frame, spec.seed)
        fresh = True
        for obj in list(world.objects):
            target = targets.get(obj.object_id)
            if target is None:
                continue
            pick = Pick(spec.seed, obj.object_id, obj.entry.name)
            picks.append(pick)
            if len(target.object_points) == 0:
                pick.refused = "no_grasp: target not visible"
                continue
            best = choose(pipeline.plan(frame, target, object_id=obj.object_id).candidates, min_score)
            if best is None:
                pick.refused = "no_grasp"
                continue
            if grasp_offset_m > 0.0:
                rng = np.random.default_rng([spec.seed, obj.object_id])
                angle, length = rng.uniform(0.0, 2.0 * np.pi), rng.uniform(0.0, grasp_offset_m)
                pose = best.pose.copy()
                pose[:2, 3] += length * np.array([np.cos(angle), np.sin(angle)])
                best = replace(best, pose=pose)
                pick.grasp_offset_m = float(length)
            if not fresh:
                world.reset()
                cell.capture()  # the cell looks again: its default place position reads the latest frame
            fresh = False
            try:
                plan = pipeline.make_plan(best, min_score=min_score)
            except PlanError as error:
                pick.refused = f"plan_refused: {error}"
                continue
            check = pipeline.plan_motion(plan, target)
            if not check.ok:
                pick.refused = f"{check.kind}: {check.reason}"
                continue
            start_z = float(world.object_center(obj.object_id)[2])
            seen: dict[str, tuple[float, float, float]] = {}
            """phase -> (the target's rise, its distance to the gripper, the fingers' opening) at the
            phase's last step report."""

            def watch(step: ExecutionStep, object_id: int = obj.object_id, z0: float = start_z,
                      seen: dict[str, tuple[float, float, float]] = seen) -> None:
                if step.phase in ("grasp", "lift", "carry"):
                    centre = world.object_center(object_id)
                    distance = float(np.linalg.norm(centre - world.ee_pose()[:3, 3]))
                    seen[step.phase] = (float(centre[2]) - z0, distance, float(step.gripper_width))

            started = time.perf_counter()
            out = pipeline.execute(plan, target, check=check, on_step=watch)
            pick.wall_seconds = time.perf_counter() - started
            pick.executed = True
            pick.sensed_success, pick.sensed_failure, pick.sensed_phase = out.success, out.failure, out.failed_phase
            pick.sensed_grasped, pick.sensed_held = out.grasped, out.held_after_carry
            pick.reason, pick.sim_seconds = out.reason, float(out.sim_seconds)
            pick.physics_success = in_tray(world, obj.object_id)
            if "lift" in seen:
                rise, distance, _ = seen["lift"]
                pick.physics_grasped = bool(rise > 0.5 * plan.lift_height and distance < HELD_DISTANCE_M)
            if "carry" in seen and "lift" in seen:
                rise, distance, _ = seen["carry"]
                pick.physics_held = bool(rise > LIFTED_M and abs(distance - seen["lift"][1]) < MOVED_WITH_HAND_M)
            pick.sensed_widths_mm = {k: round(v[2] * 1000.0, 1) for k, v in seen.items()}
        pipeline.close()
    finally:
        world.close()
    return picks


def confusion(pairs: Sequence[tuple[bool, bool]]) -> dict[str, int]:
    """(sensed, physics) pairs counted as both true, both false, sensed only, physics only."""
    return {
        "both": sum(s and p for s, p in pairs),
        "neither": sum(not s and not p for s, p in pairs),
        "sensed_only": sum(s and not p for s, p in pairs),
        "physics_only": sum(p and not s for s, p in pairs),
    }


def summarize(picks: Sequence[Pick]) -> dict[str, object]:
    run = [p for p in picks if p.executed]
    success = [(p.sensed_success, p.physics_success) for p in run]
    # The grasp is compared where physics judged it; the sensed grasp then is the lift's verdict (a pick
    # that failed after the lift had grasped).
    grasp = [(p.sensed_grasped or p.sensed_phase not in (None, "approach", "grasp", "lift"), bool(p.physics_grasped))
             for p in run if p.physics_grasped is not None]
    hold = [(p.sensed_held or p.sensed_phase in (None, "place", "retreat"), bool(p.physics_held))
            for p in run if p.physics_held is not None]
    return {
        "picks": len(run),
        "not_executed": len(picks) - len(run),
        "agreement": float(np.mean([s == p for s, p in success])) if success else None,
        "confusion": confusion(success),
        "sensed_success_rate": float(np.mean([s for s, _ in success])) if success else None,
        "physics_success_rate": float(np.mean([p for _, p in success])) if success else None,
        "grasp_agreement": float(np.mean([s == p for s, p in grasp])) if grasp else None,
        "grasp_confusion": confusion(grasp),
        "hold_agreement": float(np.mean([s == p for s, p in hold])) if hold else None,
        "hold_confusion": confusion(hold),
        "sensed_failures_by_kind": dict(Counter(p.sensed_failure for p in run if p.sensed_failure)),
        "not_executed_by_kind": dict(Counter(p.refused.split(":")[0] for p in picks if not p.executed)),
        "disagreements": [asdict(p) for p in run if p.sensed_success != p.physics_success],
        "sim_seconds_per_pick": float(np.mean([p.sim_seconds for p in run])) if run else None,
        "wall_seconds_per_pick": float(np.mean([p.wall_seconds for p in run])) if run else None,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.outcome", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenes", type=int, default=30)
    parser.add_argument("--seed", type=int, default=21000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=1, help="objects per scene (K)")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE)
    parser.add_argument("--grasp-offset-m", type=float, default=0.0,
                        help="move every chosen grasp by a seeded random horizontal offset of up to this (m), so "
                             "that some picks fail and the failure rules are judged too (default 0: as planned)")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    if args.scenes < 1 or args.objects < 1:
        parser.error("--scenes and --objects must be at least 1")
    command = "python -m benchmarks.outcome " + " ".join(argv if argv is not None else sys.argv[1:])
    load_start = os.getloadavg()
    planner = GraspPlanner()
    picks: list[Pick] = []
    started = time.perf_counter()
    specs = scene_specs(args.scenes, args.seed, args.objects)
    for i, spec in enumerate(specs):
        picks.extend(run_scene(spec, planner, args.min_score, grasp_offset_m=args.grasp_offset_m))
        print(f"[outcome] scene {i + 1}/{len(specs)}", file=sys.stderr, flush=True)
    payload: dict[str, object] = {
        "command": command,
        "scenes": args.scenes,
        "seed": args.seed,
        "objects": args.objects,
        "min_score": args.min_score,
        "grasp_offset_m": args.grasp_offset_m,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "load_average_start": [round(v, 2) for v in load_start],
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        **summarize(picks),
        "rows": [asdict(p) for p in picks],
    }
    keys = ("picks", "not_executed", "agreement", "confusion", "grasp_agreement", "hold_agreement",
            "sensed_failures_by_kind")
    # stdout gets the headline numbers; the file gets everything (rows included).
    write_report({k: payload[k] for k in keys}, None)
    write_report(payload, args.json, echo=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
