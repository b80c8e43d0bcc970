"""Clutter-removal benchmark: the VGN / GIGA protocol on our pick pipeline, in pybullet.

    python -m benchmarks.clutter --scenario pile --object-set random --objects 5 --rounds 20 --seed 0 \\
        --depth-noise dex --targets proposals --planner ours,heuristic --hand floating --workers 2 \\
        --json benchmarks/results/clutter-pile-random-dex-floating.json

**A round** (one seeded scene, ``seed + round``; every planner gets the same scenes): ``objects`` objects
are heaped (``pile``: dropped into a box that is then removed) or stood apart (``packed``) by
``sim.scene`` as the protocol builds them; the camera's depth carries ``--depth-noise`` (seeded by the
round). Then, until the round ends: observe (one fresh frame), choose a grasp, execute it, remove what
was grasped, let the scene settle and remove what left the workspace (the protocol's ``remove_and_wait``).
A round ends when the table is clear, when no grasp is proposed, or after ``--max-failures``
consecutive failures. Which grasp an attempt takes and when failures end a round are the pipeline's
table-clearing policy (``pipeline.declutter.ClearingPolicy``, the one the console's "Clear the table"
runs): the best-scored grasp offered, never one that failed before in the round
(``core.grasp.same_grasp``). ``GSR`` = successes / executed attempts, ``DR`` = successes / objects placed
(both summed over rounds, as VGN's report does). Targets and queries: ``benchmarks.clutter_targets``;
the report's sums: ``benchmarks.clutter_summary``.

**Targets** (``--targets``):

- ``proposals``: no ground truth. The pipeline's object proposals (geometry only, fixtures masked), each
  cut to the workspace volume (the 30 cm square, up to 30 cm high: all that VGN / GIGA ever see), are
  every target; each attempt takes the best-scored executable grasp over all of them.
- ``gt``: the same, with the sim's ground-truth masks of the objects still on the table
  (``PickPipeline.target_from_mask``).
- ``query``: a generated query names one object (random objects: colour, size and position words: "the
  blue object", "the biggest object", "the leftmost object", "the object nearest the tray", "the topmost
  object"; catalog objects: "the red mug" ...); only queries that name exactly one object by ground truth
  (with a margin) are asked. The detector (``--model``) grounds it through ``PickPipeline.detect``; its top
  detection is planned on. A success counts only when THAT object is lifted; each target gets up to 2
  attempts (``query_lifted_within_2`` is the share of targets lifted within them). A missed detection or
  a detection with no grasp is a failed attempt that was not executed.

**Hands** (``--hand``): ``floating`` is the protocol's free Panda hand (``sim.floating_hand``: pre-grasp
5 cm back, move in, close, retreat 10 cm; success = a finger on an object with the opening above 10%);
the planners then plan with no arm limits (``sim.floating_hand.FreeHandCell``: every pose is reachable).
``arm`` is our full Panda through ``PickPipeline.make_plan`` and ``PickPipeline.execute``: success = the
object lifted, carried and resting in the tray (it is then removed, as the protocol removes a grasped
object). The arm's straight line in is a guarded move like the free hand's (``sim.executor``: it stops
at the first contact and closes there). With ``proposals`` and ``gt`` targets the object that counts is
the one the fingers close on (``PickTarget.any_object``), as the protocol counts any object lifted; with
``query`` only the named object counts.

**Planners** (``--planner``): ``ours`` (``PickPipeline.plan``: valid grasps scoring at least
``--min-score``), ``heuristic`` (the seed's rules, ``baselines.heuristic_grasps``, no checks of ours) and
``cgn`` (Contact-GraspNet, ``baselines.contact_graspnet``; run once per attempt on every target's points
together, as the network is meant to run on a scene; each grasp goes to the target its position is
nearest). A planner that cannot run here is reported as ``{"available": false, "reason": ...}``.

**Random objects**: ``--object-set random`` uses the held-out ids 900-999 unless ``--split dev`` is given
(for tuning only; never for a reported number).

**Scale**: rounds run through ``benchmarks.runner.map_items``: ``--workers 1`` in this process,
``--workers K`` over a local Ray cluster (loopback only), ``--address`` to join one. Every round depends
on its seed only, so the results (timings aside) are the same with 1 and K workers.

**Seed sets** (``--seed-sets K``): the protocol reports K independent runs (5 x 100 rounds): set k takes
seeds ``seed + k * rounds`` onwards, and each planner's report adds every set's GSR / DR with their mean
and standard deviation. ``--compact-logs`` keeps only the grasp of each successful attempt in the
per-round logs, so a 500-round JSON stays small.

Reported (JSON): per planner GSR, DR, rounds cleared, why rounds ended, failures by kind and by phase,
plan ms per attempt (all targets' planning; median / p90) and perception ms, the per-round logs; for
the run: rounds per minute, the load average at start and end, the runner, and
``protocol_differences`` (how this protocol differs from the published one).
"""

from __future__ import annotations

import argparse
import functools
import importlib
import os
import re
import sys
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, cast, get_args

import numpy as np
import numpy.typing as npt

from benchmarks._report import write_report
from benchmarks.clutter_summary import compact_round_log, seed_set_spread, summarize
from benchmarks.clutter_targets import (
    QUERY_KINDS,
    NamedQuery,
    gt_targets,
    majority_object,
    proposal_targets,
    query_options,
)
from benchmarks.runner import map_items
from core.cell import TargetError
from core.frames import RGBDFrame
from core.grasp import GraspCandidate, PickPlan
from manipulation import DEFAULT_MIN_SCORE, GraspPlanner, PlanError
from perception import Detector, make_encoder
from perception.depth_scale import DEFAULT_DEPTH_SCALE
from perception.models.registry import DEFAULT_SPEC
from pipeline import GraspTarget, PickPipeline
from pipeline.declutter import DEFAULT_MAX_CONSECUTIVE_FAILURES, ClearingPolicy, ClearingStop
from pipeline.motion import MotionCheck
from sim import CameraConfig, SceneSpec, SimWorld
from sim.floating_hand import (
    FreeHandCell,
    execute_floating,
    objects_outside_workspace,
    remove_object,
    wait_for_rest,
)

FloatArray = npt.NDArray[np.float64]

Scenario = Literal["pile", "packed"]
ObjectSetName = Literal["catalog", "random"]
TargetMode = Literal["proposals", "gt", "query"]
Hand = Literal["arm", "floating"]
PlannerName = Literal["ours", "heuristic", "cgn"]
PLANNERS: tuple[PlannerName, ...] = get_args(PlannerName)

QUERY_ATTEMPTS = 2
ROUND_ENDS: dict[ClearingStop, str] = {"repeated failures": "consecutive_failures", "attempt limit": "attempt_limit"}
"""The clearing policy's reasons as the round logs name them."""
SETTLE_MAX_STEPS = 240  # the protocol waits for rest up to 1 s after each grasp

PROTOCOL_DIFFERENCES = (
    "objects: pybullet_data random_urdfs (held-out ids 900-999) or our catalog, not YCB / KIT; scaled into "
    "the gripper (6.5 cm grasp width) by sim.random_objects, then the protocol's random factor",
    "camera: our fixed console camera (640x480, 55 deg vertical FOV, about 1.1 m from the workspace, "
    "looking down at ~45 deg), one view, no TSDF fusion; VGN / GIGA use a side view ~0.5-0.6 m away and "
    "fuse it into a 40^3 TSDF",
    "dex noise: the same model (Gamma(1000, 0.001) factor, then p=0.5 a 5 mm field at 1/4 resolution); at "
    "our ~1.1 m range the 3% gamma factor moves depth by ~3 cm, about twice what it does at theirs",
    "workspace: 30 cm square on our table in front of the arm; the parked full Panda (home pose) and the "
    "tray stay in the scene (fixtures masked out of perception)",
    "free hand: pybullet_data's own Panda hand (same model as the arm), pre-grasp collision by an overlap "
    "query; success needs a finger (not any part of the hand) touching an object",
    "removed objects are parked out of view (static, far away) instead of deleted",
    "planners: ours / seed heuristic / Contact-GraspNet on one view's point cloud, no VGN / GIGA networks",
    "after a failure the next attempt may not repeat a grasp that failed in the round (VGN does not "
    "exclude repeats; it re-plans on a new view)",
    "full arm: the free motion to the pre-grasp pose must touch nothing; the straight line in stops at the "
    "first contact and closes there (the protocol's hand does the same); success needs the object the "
    "fingers closed on carried and resting in the tray",
)


# ----------------------------------------------------------------------------------------- config
@dataclass(frozen=True)
class ClutterConfig:
    """Everything a round depends on besides its seed and planner."""

    scenario: Scenario = "pile"
    object_set: ObjectSetName = "random"
    split: Literal["dev", "heldout"] = "heldout"
    objects: int = 5
    depth_noise: Literal["none", "dex", "sensor"] = "dex"
    targets: TargetMode = "proposals"
    hand: Hand = "floating"
    min_score: float = DEFAULT_MIN_SCORE
    max_failures: int = DEFAULT_MAX_CONSECUTIVE_FAILURES
    model: str = DEFAULT_SPEC
    query_kinds: tuple[str, ...] = QUERY_KINDS
    egl: bool = False
    depth_scale: bool = True
    """Whether the pipeline measures each frame's depth scale against the table and undoes it (its
    default); off gives the uncorrected baseline."""

    def scene_spec(self, seed: int) -> SceneSpec:
        if self.object_set == "random":
            return SceneSpec(seed=seed, num_objects=self.objects, kind=self.scenario, object_set="random",
                             random_ids=self.split)
        return SceneSpec(seed=seed, num_objects=self.objects, kind=self.scenario, graspable_only=True)

    def camera(self, seed: int) -> CameraConfig:
        return CameraConfig(depth_noise=self.depth_noise, noise_seed=seed)

    def max_attempts(self) -> int:
        """A safety cap far above what the rules allow (each success removes an object)."""
        return 3 * self.objects + 2 * self.max_failures + 2


@dataclass(frozen=True)
class RoundItem:
    """One unit of work for the runner: this planner on the scene of this seed."""

    config: ClutterConfig
    planner: str
    round_index: int
    seed: int


# ----------------------------------------------------------------------------------------- per process
@dataclass
class Kit:
    """What one process holds across rounds: our grasp planner (content-keyed cache), Contact-GraspNet
    (loaded on first use) and the detectors by model name. None of it changes a result."""

    grasp_planner: GraspPlanner = field(default_factory=GraspPlanner)
    cgn: Any = None
    detectors: dict[str, Detector] = field(default_factory=dict)

    def contact_graspnet(self) -> Any:
        if self.cgn is None:
            import torch

            from baselines.contact_graspnet import ContactGraspNetPlanner

            torch.set_num_threads(1)  # the same float results in every process, whatever its core count
            self.cgn = ContactGraspNetPlanner()
        return self.cgn

    def detector(self, model: str) -> Detector:
        if model not in self.detectors:
            self.detectors[model] = Detector(make_encoder(model))
        return self.detectors[model]


@functools.cache
def kit() -> Kit:
    """This process's kit, made on first use (a Ray worker keeps its own across the rounds it runs)."""
    return Kit()


# ----------------------------------------------------------------------------------------- planners
@dataclass
class PlanContext:
    kit: Kit
    pipeline: PickPipeline
    frame: RGBDFrame
    config: ClutterConfig
    planner: str = "ours"
    refusals: Counter[str] = field(default_factory=Counter)
    """Why candidates were refused (first reason of each, numbers stripped), for the attempt's log."""


@dataclass(frozen=True)
class Offer:
    """An executable grasp and the target (index into the attempt's targets) it is for."""

    grasp: GraspCandidate
    target: int


PlanFn = Callable[[PlanContext, list[GraspTarget]], list[Offer]]


def _plan_ours(ctx: PlanContext, targets: list[GraspTarget]) -> list[Offer]:
    offers: list[Offer] = []
    for k, target in enumerate(targets):
        grasps = ctx.pipeline.plan(ctx.frame, target, object_id=k)
        offers += [Offer(g, k) for g in grasps.candidates if g.valid and g.score >= ctx.config.min_score]
        for g in grasps.candidates:
            if g.refusal is not None:
                ctx.refusals[_reason_kind(g.refusal)] += 1
            elif g.score < ctx.config.min_score:
                ctx.refusals["score below --min-score"] += 1
    return offers


def _reason_kind(refusal: str) -> str:
    """A refusal's first reason without its numbers ('left finger hits the table (reaches -9.9 cm ...)' ->
    'left finger hits the table')."""
    first = refusal.split(";")[0].strip()
    return re.sub(r"\s*\(.*", "", first)


def _plan_heuristic(ctx: PlanContext, targets: list[GraspTarget]) -> list[Offer]:
    from baselines.heuristic_grasps import plan_heuristic_grasps

    offers: list[Offer] = []
    for k, target in enumerate(targets):
        if len(target.object_points) == 0:
            continue
        grasps = plan_heuristic_grasps(target.object_points, target.scene_points, ctx.pipeline.cell.table_height,
                                       object_id=k)
        offers += [Offer(g, k) for g in grasps if g.valid]
    return offers


def _plan_cgn(ctx: PlanContext, targets: list[GraspTarget]) -> list[Offer]:
    from scipy.spatial import KDTree

    clouds = [t.object_points for t in targets if len(t.object_points)]
    if not clouds:
        return []
    owners = np.concatenate([np.full(len(t.object_points), k) for k, t in enumerate(targets) if len(t.object_points)])
    union = np.vstack(clouds)
    tree = KDTree(union)
    scene = targets[0].scene_points  # every point but target 0's: drop the other targets' points from it
    if len(scene):
        d, _ = tree.query(scene, k=1, distance_upper_bound=0.003)
        scene = scene[~np.isfinite(d)]
    grasps = ctx.kit.contact_graspnet().plan(union, scene, object_id=None)
    if not grasps:
        return []
    _, nearest = tree.query(np.array([g.position for g in grasps]), k=1)
    owner_of = [int(owners[int(i)]) for i in np.atleast_1d(nearest)]
    return [Offer(replace(g, object_id=o), o) for g, o in zip(grasps, owner_of, strict=True)]


PLANNER_FNS: dict[str, PlanFn] = {"ours": _plan_ours, "heuristic": _plan_heuristic, "cgn": _plan_cgn}
"""Planner name -> how it offers grasps for an attempt's targets (tests may add their own)."""


def planner_available(name: str) -> tuple[bool, str]:
    if name == "cgn":
        return kit().contact_graspnet().available()
    return (True, "") if name in PLANNER_FNS else (False, f"unknown planner {name!r}")


# ----------------------------------------------------------------------------------------- a round
@dataclass
class Attempt:
    """One attempt's log. ``ms`` holds its timings (left out when comparing runs)."""

    index: int
    executed: bool = False
    success: bool = False
    failure: str | None = None
    phase: str | None = None
    reason: str = ""
    target_object: str | None = None
    """Ground truth under the target (log only; proposals are chosen without it)."""
    lifted_object: str | None = None
    query: str | None = None
    query_kind: str | None = None
    named_object: str | None = None
    targets: int = 0
    offers: int = 0
    grasp: str = ""
    grasp_position: list[float] = field(default_factory=list)
    approach_deg: float | None = None
    refusals: dict[str, int] = field(default_factory=dict)
    """Our planner's refused candidates by reason (the 4 commonest), when the attempt found no grasp."""
    motion_refusals: list[str] = field(default_factory=list)
    """Grasps whose motion was refused before the arm moved (no motion, or the twin), in order, each
    replaced by the next best: the reasons."""
    ms: dict[str, float] = field(default_factory=dict)


def _settle_and_clear(world: SimWorld, present: list[int]) -> list[int]:
    """The protocol's remove_and_wait: wait for rest, remove objects outside the workspace, repeat."""
    removed: list[int] = []
    for _ in range(3):
        wait_for_rest(world, present, SETTLE_MAX_STEPS)
        gone = objects_outside_workspace(world, present)
        if not gone:
            break
        for oid in gone:
            remove_object(world, oid)
            present.remove(oid)
            removed.append(oid)
    return removed


def _checked_motion(ctx: PlanContext, offer: Offer, target: GraspTarget) -> tuple[PickPlan, MotionCheck] | str:
    """The plan and its checked motion for an arm offer, or why there is none (the plan refused)."""
    min_score = ctx.config.min_score if ctx.planner == "ours" else 0.0
    try:
        plan = ctx.pipeline.make_plan(offer.grasp, min_score=min_score)
    except PlanError as exc:
        return str(exc)
    return plan, ctx.pipeline.plan_motion(plan, target)


def _execute(ctx: PlanContext, world: SimWorld, offer: Offer, target: GraspTarget, present: list[int],
             att: Attempt, checked: tuple[PickPlan, MotionCheck] | str | None = None) -> int | None:
    """Run the offer with the configured hand; fills ``att``; returns the object id lifted (None: none)."""
    names = [o.entry.name for o in world.objects]
    t0 = time.perf_counter()
    try:
        if ctx.config.hand == "floating":
            out, held = execute_floating(world, offer.grasp.pose, present)
            att.executed = True
            att.success, att.failure, att.phase, att.reason = out.success, out.failure, out.failed_phase, out.reason
            return held if out.success else None
        # our planner's offers already meet --min-score; a baseline's grasps carry its own scores
        checked = checked if checked is not None else _checked_motion(ctx, offer, target)
        if isinstance(checked, str):
            att.failure, att.phase, att.reason = "plan_refused", "planning", checked
            return None
        plan, check = checked
        try:
            judged = world.target_object(target.pick_target)
        except TargetError as exc:
            att.failure, att.phase, att.reason = "target_not_object", "planning", str(exc)
            return None
        att.ms["motion"] = check.timings_ms.get("total", 0.0)
        outcome = ctx.pipeline.execute(plan, target, check=check)
        att.executed = True
        att.success = bool(outcome.success)
        att.failure = None if outcome.success else (outcome.failure or "unknown")
        att.phase = outcome.failed_phase
        att.reason = outcome.reason
        att.target_object = names[judged]
        picked = outcome.picked_object if outcome.picked_object is not None else judged
        return picked if outcome.success else None
    finally:
        att.ms["execute"] = (time.perf_counter() - t0) * 1000.0


def run_round(item: RoundItem) -> dict[str, Any]:
    """One round of the protocol (see the module docstring); returns its log as a dict."""
    cfg, seed = item.config, item.seed
    plan_fn = PLANNER_FNS[item.planner]
    k = kit()
    t_round = time.perf_counter()
    world = SimWorld(cfg.scene_spec(seed), camera=cfg.camera(seed), use_egl=None if cfg.egl else False)
    try:
        names = [o.entry.name for o in world.objects]
        cell = FreeHandCell(world) if cfg.hand == "floating" else world
        detector = k.detector(cfg.model) if cfg.targets == "query" else None
        pipeline = PickPipeline(cell, detector, planner=k.grasp_planner,
                                depth_scale=DEFAULT_DEPTH_SCALE if cfg.depth_scale else None)
        present = [o.object_id for o in world.objects]
        placed = len(present)
        rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
        attempts: list[Attempt] = []
        policy = ClearingPolicy(cfg.max_failures, max_attempts=cfg.max_attempts())
        removed_outside: list[int] = []
        named: NamedQuery | None = None
        named_tries = 0
        query_log: list[dict[str, Any]] = []
        end = "attempt_limit"
        end_detail: dict[str, Any] = {}
        while True:
            if not present:
                end = "table_clear"
                break
            att = Attempt(index=len(attempts))
            t0 = time.perf_counter()
            frame = pipeline.observe()
            ctx = PlanContext(k, pipeline, frame, cfg, item.planner)
            if cfg.targets == "query":
                if named is None or named_tries >= QUERY_ATTEMPTS or named.object_id not in present:
                    options = query_options(world, present, frame, cfg.query_kinds)
                    if not options:
                        end = "no_query"
                        break
                    named = options[int(rng.integers(len(options)))]
                    named_tries = 0
                    query_log.append({"object": names[named.object_id], "kind": named.kind, "query": named.text,
                                      "lifted_within": None})
                named_tries += 1
                att.query, att.query_kind, att.named_object = named.text, named.kind, names[named.object_id]
                try:
                    result = pipeline.detect(frame, named.text)
                    refused = None
                except ValueError as exc:  # perception's QueryError: the query was not accepted
                    result, refused = None, str(exc)
                att.ms["perceive"] = (time.perf_counter() - t0) * 1000.0
                targets = ([pipeline.target_from_detection(frame, result, result.detections[0])]
                           if result is not None and result.detections else [])
                if targets:
                    truth = majority_object(frame, targets[0].pick_target.mask)
                    att.target_object = names[truth] if truth is not None else None
                if refused is not None:
                    att.failure, att.phase, att.reason = "query_refused", "detect", refused
                elif not targets:
                    att.failure, att.phase, att.reason = "not_detected", "detect", "no detection above threshold"
            elif cfg.targets == "gt":
                targets = gt_targets(pipeline, frame, present, seed * 1000 + len(attempts), names)
                att.ms["perceive"] = (time.perf_counter() - t0) * 1000.0
            else:
                targets = proposal_targets(pipeline, frame)
                att.ms["perceive"] = (time.perf_counter() - t0) * 1000.0
            att.targets = len(targets)
            offer: Offer | None = None
            if targets:
                t1 = time.perf_counter()
                try:
                    offers = plan_fn(ctx, targets)
                    error = None
                except Exception as exc:  # a planner crash is no grasp, reported with its reason
                    offers, error = [], f"{type(exc).__name__}: {exc}"
                att.ms["plan"] = (time.perf_counter() - t1) * 1000.0
                att.offers = len(offers)
                offer = policy.choose(offers, lambda o: o.grasp)
                if offer is None:
                    att.refusals = dict(ctx.refusals.most_common(4))
                    att.failure, att.phase = "no_grasp", "planning"
                    att.reason = error or ("every offered grasp failed before in this round" if offers
                                           else "no executable grasp offered")
            checked: tuple[PickPlan, MotionCheck] | str | None = None
            while offer is not None and cfg.hand == "arm":
                checked = _checked_motion(ctx, offer, targets[offer.target])
                if isinstance(checked, str) or checked[1].ok:
                    break
                # refused before the arm moved: not an attempt; the next best grasp instead
                att.motion_refusals.append(f"{checked[1].kind}: {checked[1].reason}")
                policy.refuse(offer.grasp)
                offer, checked = policy.choose(offers, lambda o: o.grasp), None
                if offer is None:
                    att.failure, att.phase = "no_grasp", "planning"
                    att.reason = f"every offered grasp's motion was refused ({len(att.motion_refusals)})"
            if offer is None:
                if cfg.targets != "query":
                    end = "no_grasp"  # the protocol: a round ends when no grasp is proposed
                    if not targets:
                        end = "no_target"
                    end_detail = {"targets": att.targets, "offers": att.offers, "reason": att.reason,
                                  "refusals": att.refusals}
                    if att.motion_refusals:
                        attempts.append(att)  # not executed, but its refused motions are the round's log
                    break
                attempts.append(att)
                stop = policy.record(False)
                if stop is not None:
                    end = ROUND_ENDS[stop]
                    break
                continue
            target = targets[offer.target]
            g = offer.grasp
            att.grasp = g.summary()
            att.grasp_position = [round(float(v), 4) for v in g.position]
            att.approach_deg = round(float(np.degrees(np.arccos(np.clip(-g.pose[2, 2], -1.0, 1.0)))), 1)
            truth = majority_object(frame, target.pick_target.mask)
            att.target_object = names[truth] if truth is not None else None
            lifted = _execute(ctx, world, offer, target, present, att, checked)
            if lifted is not None:
                att.lifted_object = names[lifted]
                remove_object(world, lifted)
                present.remove(lifted)
            if cfg.targets == "query" and named is not None:
                ok = lifted is not None and lifted == named.object_id
                if att.success and not ok:
                    att.success, att.failure, att.phase = False, "wrong_object", "grasp"
                    att.reason = f"lifted {att.lifted_object}, not the named {names[named.object_id]}"
                if ok:
                    query_log[-1]["lifted_within"] = named_tries
            removed_outside += _settle_and_clear(world, present)
            attempts.append(att)
            stop = policy.record(att.success, g)
            if stop is not None:
                end = ROUND_ENDS[stop]
                break
        if not present:
            end = "table_clear"
        successes = sum(a.success for a in attempts)
        return {
            "round": item.round_index,
            "seed": seed,
            "planner": item.planner,
            "objects": placed,
            "object_names": names,
            "attempts": [asdict(a) for a in attempts],
            "executed": sum(a.executed for a in attempts),
            "successes": successes,
            "removed_outside_workspace": [names[i] for i in removed_outside],
            "left_on_table": [names[i] for i in present],
            "end": end,
            "end_detail": end_detail,
            "queries": query_log,
            "wall_s": round(time.perf_counter() - t_round, 3),
        }
    finally:
        world.close()


def run_benchmark(config: ClutterConfig, planners: Sequence[str], rounds: int, seed: int, *, workers: int = 1,
                  address: str | None = None, progress: bool = True, seed_sets: int = 1,
                  compact_logs: bool = False) -> dict[str, Any]:
    """Every planner on the same seeded scenes; the report (see the module docstring).

    ``seed_sets`` independent runs of ``rounds`` rounds each (seeds ``seed`` .. ``seed + seed_sets *
    rounds - 1``, set k starting at ``seed + k * rounds``); with more than one, each planner's report
    also has the spread over the sets (``seed_sets``: per set, mean and standard deviation)."""
    if seed_sets < 1:
        raise ValueError("seed_sets must be at least 1")
    load_start = os.getloadavg()
    unavailable: dict[str, str] = {}
    for name in planners:
        ok, why = planner_available(name)
        if not ok:
            unavailable[name] = why
            if progress:
                print(f"[clutter] {name} unavailable: {why}", file=sys.stderr, flush=True)
    runnable = [p for p in planners if p not in unavailable]
    total = rounds * seed_sets
    items = [RoundItem(config, p, r, seed + r) for p in runnable for r in range(total)]
    sets = [(seed + k * rounds, seed + (k + 1) * rounds - 1) for k in range(seed_sets)]
    started = time.perf_counter()

    def report(i: int, result: dict[str, Any]) -> None:
        if progress:
            print(f"[clutter] {i + 1}/{len(items)} {result['planner']} round {result['round']}: "
                  f"{result['successes']}/{result['objects']} in {result['executed']} attempts, {result['end']} "
                  f"({result['wall_s']:.1f} s)", file=sys.stderr, flush=True)

    # by its importable name: under `python -m benchmarks.clutter` this module is __main__, which Ray
    # would pickle by value (with its process-local planners)
    fn = importlib.import_module("benchmarks.clutter").run_round
    results, info = map_items(fn, items, workers=workers, address=address, on_result=report)
    wall = time.perf_counter() - started
    summaries: list[dict[str, Any]] = [
        {"planner": p, "available": False, "reason": unavailable[p]} if p in unavailable else summarize(results, p)
        for p in planners
    ]
    if seed_sets > 1:
        for summary in summaries:
            if summary["available"]:
                summary["seed_sets"] = seed_set_spread(results, summary["planner"], sets)
    return {
        "config": {**asdict(config), "query_kinds": list(config.query_kinds)},
        "rounds": total,
        "seed": seed,
        "seeds": [seed, seed + total - 1],
        "seed_sets": [list(s) for s in sets],
        "planners": list(planners),
        "results": summaries,
        "wall_seconds": round(wall, 1),
        "rounds_per_minute": round(len(items) / (wall / 60.0), 2) if wall > 0 and items else None,
        "load_average_start": [round(v, 2) for v in load_start],
        "load_average_end": [round(v, 2) for v in os.getloadavg()],
        "cpu_count": os.cpu_count(),
        "runner": info.as_dict(),
        "renderer": "egl" if config.egl else "tiny",
        "protocol_differences": list(PROTOCOL_DIFFERENCES),
        "round_logs": [compact_round_log(r) for r in results] if compact_logs else results,
        "round_logs_compact": compact_logs,
    }


# ----------------------------------------------------------------------------------------- CLI
def parse_planners(text: str) -> list[str]:
    names = [p.strip() for p in text.split(",") if p.strip()]
    for name in names:
        if name not in PLANNERS:
            raise SystemExit(f"error: unknown planner {name!r} (available: {', '.join(PLANNERS)})")
    return names


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.clutter", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenario", choices=get_args(Scenario), default="pile")
    parser.add_argument("--object-set", choices=get_args(ObjectSetName), default="random")
    parser.add_argument("--split", choices=("dev", "heldout"), default=None,
                        help="random ids: heldout (900-999, the default, every reported number) or dev (0-899, tuning)")
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=20, help="rounds per seed set")
    parser.add_argument("--seed", type=int, default=0, help="round r uses scene seed S + r")
    parser.add_argument("--seed-sets", type=int, default=1,
                        help="independent runs of --rounds rounds on consecutive seeds (the protocol: 5 x 100); "
                             "the report adds each set's GSR / DR and their mean and spread")
    parser.add_argument("--compact-logs", action="store_true",
                        help="keep only the grasp of each successful attempt in the per-round logs (long runs)")
    parser.add_argument("--depth-noise", choices=("none", "dex", "sensor"), default="dex")
    parser.add_argument("--targets", choices=get_args(TargetMode), default="proposals")
    parser.add_argument("--no-depth-scale", action="store_true",
                        help="take frames as the camera gives them (baseline): no depth-scale check against the table")
    parser.add_argument("--planner", default="ours,heuristic", help=f"comma-separated: {', '.join(PLANNERS)}")
    parser.add_argument("--hand", choices=get_args(Hand), default="floating")
    parser.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE, help="our planner's score threshold")
    parser.add_argument("--max-failures", type=int, default=DEFAULT_MAX_CONSECUTIVE_FAILURES,
                        help="consecutive failures that end a round (the protocol: 2)")
    parser.add_argument("--model", default=DEFAULT_SPEC, help="detector backend for --targets query")
    parser.add_argument("--query-kinds", default=",".join(QUERY_KINDS), help="query kinds to generate")
    parser.add_argument("--egl", action="store_true", help="render with EGL where available (default: tiny renderer)")
    parser.add_argument("--workers", type=int, default=1, help="1: in this process; K: a local Ray cluster of K")
    parser.add_argument("--address", default=None, help="join this Ray cluster instead of starting one")
    parser.add_argument("--json", type=Path, default=None, help="write the report here")
    args = parser.parse_args(argv)
    if args.rounds < 1 or args.seed_sets < 1 or args.objects < 1:
        parser.error("--rounds, --seed-sets and --objects must be at least 1")
    if args.split is not None and args.object_set != "random":
        parser.error("--split applies to --object-set random only")
    kinds = tuple(k.strip() for k in args.query_kinds.split(",") if k.strip())
    for kind in kinds:
        if kind not in QUERY_KINDS:
            parser.error(f"unknown query kind {kind!r} (available: {', '.join(QUERY_KINDS)})")
    config = ClutterConfig(
        scenario=args.scenario,
        object_set=args.object_set,
        split=cast("Literal['dev', 'heldout']", args.split or "heldout"),
        objects=args.objects,
        depth_noise=args.depth_noise,
        targets=args.targets,
        hand=args.hand,
        min_score=args.min_score,
        max_failures=args.max_failures,
        model=args.model,
        query_kinds=kinds,
        egl=args.egl,
        depth_scale=not args.no_depth_scale,
    )
    if config.object_set == "random" and config.split == "dev":
        print("[clutter] dev ids 0-899: for tuning only, never a reported number", file=sys.stderr, flush=True)
    payload = run_benchmark(config, parse_planners(args.planner), args.rounds, args.seed, workers=args.workers,
                            address=args.address, seed_sets=args.seed_sets, compact_logs=args.compact_logs)
    payload = {"command": "python -m benchmarks.clutter " + " ".join(argv if argv is not None else sys.argv[1:]),
               **payload}
    keys = ("planner", "available", "reason", "rounds", "objects", "executed", "successes", "gsr", "dr",
            "plan_ms_median", "plan_ms_p90", "end_reasons", "failures_by_kind", "query", "seed_sets")
    write_report({"results": [{k: r[k] for k in keys if k in r} for r in payload["results"]],
                  "rounds_per_minute": payload["rounds_per_minute"],
                  "load_average_end": payload["load_average_end"]}, None)
    write_report(payload, args.json, echo=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
