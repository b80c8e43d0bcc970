"""``benchmarks.pick --cell ros``: the same trials with the arm in another process, driven through ROS 2.

For every target of a scene a fresh ``pick-console ros-sim`` runs the scene (same spec: seed, entries
or count; the tiny renderer, as the in-process benchmark renders; goals as fast as the sim computes,
so that the run takes minutes, not the picks' real time) and the console's pipeline in this process
drives it through :class:`ros.cell.RosCell`: the frame from the camera topics, the layout from
``cell/fixtures``, the arm through FollowJointTrajectory and GripperCommand, the outcome from the
sensors (``pipeline.sensed``). The target is the object's ground-truth mask in an in-process render of
the same scene (the ROS frame must equal it, which each trial checks). The pick's physics judgement
comes from ``ros-sim`` itself: ``cell/scene`` says, after every goal, whether each object rests in the
tray (``sim.scene.TrayRegion.holds``, the in-process executor's rule). A trial's ``success`` is that
judgement; ``sensed_success`` is what the sensors said.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.pick_trials import PLANNER_FNS, Planners, PlanRequest, Trial, choose
from sim import SceneSpec, SimWorld

SCENE_SETTLE_S = 1.0
"""After the pick, wait until ``cell/scene`` has been quiet this long (it is republished after every goal)."""


def sim_args(spec: SceneSpec) -> list[str]:
    """``ros-sim`` arguments for ``spec``'s scene, as fast as the sim computes, without the pick action."""
    args = ["ros-sim", "--no-pick", "--seed", str(spec.seed), "--tiny-renderer", "--no-realtime"]
    if spec.entries:
        args += ["--entries", ",".join(spec.entries)]
    else:
        args += ["--objects", str(spec.num_objects)] + (["--graspable-only"] if spec.graspable_only else [])
    return args


def _scene_after(cell: Any, revision: int, timeout_s: float = 10.0) -> dict[str, Any]:
    """The latest ``cell/scene`` once it moved past ``revision`` and went quiet."""
    deadline = time.monotonic() + timeout_s
    last, since = -1, time.monotonic()
    while time.monotonic() < deadline:
        scene = cell.stream.scene
        rev = int(scene.get("revision", -1))
        if rev != last:
            last, since = rev, time.monotonic()
        elif rev > revision and time.monotonic() - since >= SCENE_SETTLE_S:
            return scene
        time.sleep(0.05)
    raise TimeoutError(f"cell/scene did not move past revision {revision} within {timeout_s:.0f} s")


def run_scene_ros(spec: SceneSpec, min_score: float, kit: Planners | None = None, log_dir: Path | None = None) -> list[dict]:
    """Every graspable target of ``spec`` picked through ROS (see the module docstring); Trial dicts
    with ``cell`` "ros" and ``sensed_success`` / ``sensed_failure``."""
    from pipeline import PickPipeline
    from ros.cell import RosCell
    from ros.testing import RosProcess, ros_env

    ros_env()
    kit = kit if kit is not None else Planners()
    log_dir = log_dir or Path(tempfile.mkdtemp(prefix="pick-ros-"))
    local = SimWorld(spec, use_egl=False)
    try:
        truth = local.render()
        objects = [o for o in local.objects if o.entry.graspable]
    finally:
        local.close()
    assert truth.segmentation is not None
    trials: list[dict] = []
    for obj in objects:
        trial = Trial(spec.seed, obj.object_id, obj.entry.name, obj.entry.category, "ours", 0.0, 0, 0)
        row: dict[str, Any] = {}
        with RosProcess(sim_args(spec), log_dir / f"sim-{spec.seed}-{obj.object_id}.log") as sim:
            sim.wait_for("ros-sim ready", 180)
            cell = RosCell()
            pipeline = PickPipeline(cell, planner=kit.grasp_planner)
            try:
                frame = pipeline.observe()
                offset = float(np.nanmax(np.abs(frame.depth - truth.depth)))
                if offset > 1e-4:
                    raise RuntimeError(f"the ROS frame is not the in-process render (depth differs by {offset:.4f} m)")
                target = pipeline.target_from_mask(frame, truth.segmentation == obj.object_id, seed=spec.seed,
                                                   label=obj.entry.name)
                if len(target.object_points) == 0:
                    trial.failure, trial.reason = "no_grasp", "target not visible"
                    trials.append(trial.__dict__ | {"cell": "ros"})
                    continue
                started = time.perf_counter()
                grasps = PLANNER_FNS["ours"](PlanRequest(kit, pipeline, frame, target, obj.object_id))
                trial.plan_ms = (time.perf_counter() - started) * 1000.0
                trial.n_candidates, trial.n_valid = len(grasps), sum(g.valid for g in grasps)
                best = choose(grasps, min_score)
                if best is None:
                    trial.failure = "no_grasp"
                    trial.reason = (grasps[0].refusal if grasps else "no candidates") or "below threshold"
                    trials.append(trial.__dict__ | {"cell": "ros"})
                    continue
                trial.grasp = best.summary()
                plan = pipeline.make_plan(best, min_score=min_score)
                t0 = time.perf_counter()
                check = pipeline.plan_motion(plan, target)
                trial.motion_ms = check.timings_ms.get("total", 0.0)
                trial.motion = "clear" if check.ok else f"{check.kind}: {check.reason}"
                scene: dict[str, Any] = dict(cell.stream.scene)
                revision = int(scene.get("revision", 0))
                out = pipeline.execute(plan, target, check=check)
                trial.wall_seconds = time.perf_counter() - t0
                scene = _scene_after(cell, revision) if check.ok else scene
                in_tray = bool(scene["objects"][obj.object_id]["in_tray"])
                trial.success, trial.grasped = in_tray, bool(out.grasped)
                trial.failure = None if in_tray else (out.failure or "unknown")
                trial.failed_phase, trial.reason = out.failed_phase, out.reason
                trial.sim_seconds = float(out.sim_seconds)
                row = {"sensed_success": bool(out.success), "sensed_failure": out.failure}
            finally:
                pipeline.close()
                cell.close()
        trials.append(trial.__dict__ | {"cell": "ros"} | row)
    return trials


def agreement(trials: list[dict]) -> dict[str, object]:
    """How often the sensors' verdict matched physics' on the executed ROS trials."""
    judged = [t for t in trials if "sensed_success" in t]
    same = [t["sensed_success"] == t["success"] for t in judged]
    return {
        "executed": len(judged),
        "sensed_vs_physics_agreement": float(np.mean(same)) if same else None,
        "disagreements": [
            {k: t[k] for k in ("scene_seed", "entry", "success", "sensed_success", "sensed_failure", "reason")}
            for t in judged if t["sensed_success"] != t["success"]
        ],
    }


def pair_differences(sim_trials: list[dict], ros_trials: list[dict]) -> list[dict[str, object]]:
    """The targets whose pick succeeded on one path and not the other (same scene, same target)."""
    ros = {(t["scene_seed"], t["target"]): t for t in ros_trials}
    out = []
    for t in sim_trials:
        r = ros.get((t["scene_seed"], t["target"]))
        if r is not None and bool(r["success"]) != bool(t["success"]):
            out.append({"scene_seed": t["scene_seed"], "entry": t["entry"], "sim": t["success"], "ros": r["success"],
                        "sim_reason": t["reason"], "ros_reason": r["reason"]})
    return out

