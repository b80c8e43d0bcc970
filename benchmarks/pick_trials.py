"""The pieces of the pick benchmark's trials that both of its paths use: the planners, one request,
the choice of grasp, the seeded scenes and a trial's record (``benchmarks.pick`` runs the trials in
process, ``benchmarks.pick_ros`` through ROS 2)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from baselines.contact_graspnet import ContactGraspNetPlanner
from baselines.heuristic_grasps import plan_heuristic_grasps
from core.cell import FailureKind
from core.frames import RGBDFrame
from manipulation import GraspCandidate, GraspPlanner
from pipeline import GraspSet, GraspTarget, PickPipeline
from sim import CATALOG, SceneSpec, SimWorld

PlannerName = Literal["ours", "heuristic", "cgn", "heuristic_checked", "cgn_checked"]
PLANNERS: tuple[PlannerName, ...] = get_args(PlannerName)
TrialFailure = Literal["no_grasp", "plan_refused", "unknown"] | FailureKind
"""Why a trial failed: the planner offered no executable grasp, make_pick_plan refused it, or the
cell's failure kind (``unknown``: the cell reported a failed pick without one)."""


@dataclass
class Planners:
    """The planners one benchmark process holds, and with them every cache and model they keep:
    our :class:`GraspPlanner` (every scene's pipeline plans with it) and Contact-GraspNet (its network
    loads on first use)."""

    grasp_planner: GraspPlanner = field(default_factory=GraspPlanner)
    cgn: ContactGraspNetPlanner = field(default_factory=ContactGraspNetPlanner)

    def pipeline(self, world: SimWorld) -> PickPipeline:
        """The console's pick pipeline over this scene's cell (no detector: targets come from masks)."""
        return PickPipeline(world, planner=self.grasp_planner)


@dataclass(frozen=True)
class PlanRequest:
    """What every planner gets for one target: the same frame and clouds (``GraspTarget``: the
    ground-truth mask back-projected, the rest of the frame with the fixtures masked out and thinned
    by the pipeline), through the same pipeline and cell."""

    planners: Planners
    pipeline: PickPipeline
    frame: RGBDFrame
    target: GraspTarget
    object_id: int


def ground_truth_targets(pipeline: PickPipeline, world: SimWorld, frame: RGBDFrame, seed: int) -> dict[int, GraspTarget]:
    """Every graspable object of the world's scene as a target, from its ground-truth mask in
    ``frame`` (built before anything moves, so every target sees the scene as rendered)."""
    assert frame.segmentation is not None, "the sim's frames carry the ground-truth segmentation"
    return {
        obj.object_id: pipeline.target_from_mask(frame, frame.segmentation == obj.object_id, seed=seed,
                                                 label=obj.entry.name)
        for obj in world.objects
        if obj.entry.graspable
    }


# ----------------------------------------------------------------------------------------- planners
def _ours(req: PlanRequest) -> list[GraspCandidate]:
    return req.pipeline.plan(req.frame, req.target, object_id=req.object_id).candidates


def _heuristic(req: PlanRequest) -> list[GraspCandidate]:
    return plan_heuristic_grasps(req.target.object_points, req.target.scene_points, req.pipeline.cell.table_height,
                                 object_id=req.object_id)


def _cgn(req: PlanRequest) -> list[GraspCandidate]:
    return req.planners.cgn.plan(req.target.object_points, req.target.scene_points, object_id=req.object_id)


def _checked(base: Callable[[PlanRequest], list[GraspCandidate]]) -> Callable[[PlanRequest], list[GraspCandidate]]:
    """A baseline's candidates, in the baseline's order, through our checks (the pipeline's rescore,
    same viewpoint and reachability as ours); refused ones dropped."""

    def run(req: PlanRequest) -> list[GraspCandidate]:
        proposed = GraspSet(req.target, base(req), req.pipeline.viewpoint(req.frame), 0.0)
        out = []
        for g in proposed.candidates:
            if req.pipeline.rescore(proposed, g.pose, object_id=req.object_id).valid:
                out.append(GraspCandidate(pose=g.pose, width=g.width, approach=g.approach, score=g.score,
                                          score_parts=g.score_parts, refusal=None, object_id=g.object_id))
        return out

    return run


PLANNER_FNS: dict[PlannerName, Callable[[PlanRequest], list[GraspCandidate]]] = {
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
    planner: PlannerName
    plan_ms: float
    n_candidates: int
    n_valid: int
    success: bool = False
    grasped: bool = False
    failure: TrialFailure | None = None
    failed_phase: str | None = None
    reason: str = ""
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    grasp: str = ""
    motion_ms: float = 0.0
    """Planning, timing and the twin check of the whole pick's motion."""
    motion: str = ""
    """The motion check's verdict: "clear", or its kind and reason."""
