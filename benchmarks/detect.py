"""Grounding benchmark: proposals detector vs the seed's sliding-window baseline, same frames, same queries.

    python -m benchmarks.detect --scenes 20 --seed 1000 --detector proposals,sliding-window \\
        --model embedded --json benchmarks/results/detect-embedded.json

Renders seeded scenes (5-8 objects unless ``--objects``), asks for each object a query built from its
ground truth (its category when unique in the scene, its colour + category when that pair is unique;
``--phrasings FILE`` words them from a JSON object mapping category -> phrasings with ``{color}``),
spatial queries whose answer is unambiguous in the scene (superlatives, ordinals, left of / right of /
next to a uniquely named object), and one query per scene naming an absent object. Every detector
answers the same queries on the same frames, all queries of a frame in one ``detect_many`` call
(rendering excluded from latency, one untimed warm-up call first). Ours runs through the console's
pick pipeline over the scene's ``SimWorld`` (``PickPipeline.detect_many``: the cell's fixtures masked
out of the proposals, its named regions for "in the tray"), so the numbers are the console's.

Rules. A target: an object the camera shows (:func:`visibility`: 20 pixels, 0.5 cm^2 and at least half of
its projection in the image); the queries for objects mostly out of the image are answered too and reported
apart (``by_image_edge.mostly_out``, ``grounding_top1_with_mostly_out``). A hit: the top detection clears
the detector's default threshold and its mask has IoU >= 0.5 with the sim's segmentation of the target. A false positive: an absent object's query whose top
detection clears the threshold. ``mask_iou_median``: per target, the best IoU of any proposal (or
window) with its mask: how well the detector can delineate objects at all. ``box_hit_top1``
(extra, lenient): the top detection clears the threshold and its box contains the centroid
of the target's mask (localisation at the detector's own box granularity, windows included). Latency is per frame
(query to detections for all the frame's queries); ``encoder_passes_per_frame`` counts image-encoder
forwards. ``spatial_relation_accuracy``: the relation alone, with ground-truth naming: the candidates
are the proposals that match (IoU >= 0.5) the ground-truth objects the target phrase names, the
reference is the proposal matching the named reference object, and :func:`perception.spatial.resolve`
must pick the target; cases where a named object has no matching proposal are counted as unresolved.
``touching_mask_iou_median``: proposal masks on crafted ray-cast scenes of touching objects (the sim's
scenes keep objects 2 cm apart). With two detectors in one call, ``speedup`` = the sliding window's
median latency / the proposals detector's, measured in the same run (scenes interleaved).

Depth noise (``--depth-noise none|dex|sensor``, ``sim.noise``): the sim camera's, seeded per scene by the
scene's seed, so a run replays the same noise. Several kinds (``--depth-noise none,dex``) render each
scene once per kind, right after one another, and answer the same queries (the ground truth does not
change with the depth); each result names its ``depth_noise`` and ``latency_vs_noise_free`` compares
latencies measured back to back (median over scenes of the per-scene ratio, and the ratio of medians),
the fairest comparison on a loaded machine. The cell's table height reaches the proposals through the
detector's settings, so a depth scale error (dex's Gamma factor) is measured and undone.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, cast, get_args


def _thread_env_from_argv(argv: list[str]) -> None:
    """``--threads N`` also caps OpenMP (open3d) and OpenBLAS (numpy): they read the environment once,
    at import, so this runs before numpy / open3d / torch are imported (command line runs only)."""
    if "--threads" in argv:
        i = argv.index("--threads")
        if i + 1 < len(argv) and argv[i + 1].isdigit() and int(argv[i + 1]) > 0:
            for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
                os.environ.setdefault(var, argv[i + 1])


if __name__ == "__main__":
    _thread_env_from_argv(sys.argv[1:])

import numpy as np  # noqa: E402

from baselines.sliding_window import SlidingWindowDetector  # noqa: E402
from benchmarks._report import write_report  # noqa: E402
from core import vocabulary as vocab  # noqa: E402
from core.detection import DetectionResult, ObjectProposal, touches_image_edge  # noqa: E402
from core.frames import RGBDFrame  # noqa: E402
from perception import Detector, make_encoder  # noqa: E402
from perception.depth_scale import correct_depth_scale  # noqa: E402
from perception.query import parse_query  # noqa: E402
from perception.spatial import depth_at, lateral_at, resolve  # noqa: E402
from pipeline import PickPipeline  # noqa: E402
from sim import CATALOG, CameraConfig, SceneSpec, SimWorld  # noqa: E402
from sim.camera import camera_pose  # noqa: E402
from sim.cameras import NAMED_CAMERAS, CameraVariant, parse_cameras  # noqa: E402
from sim.noise import DEPTH_NOISE_KINDS, DepthNoise, check_kind  # noqa: E402

DetectorName = Literal["proposals", "sliding-window"]
DETECTORS: tuple[DetectorName, ...] = get_args(DetectorName)
AnyDetector = Detector | SlidingWindowDetector
POS_MARGIN_M = 0.02
LATERAL_MARGIN = 0.02  # tangent of the bearing (``perception.spatial.lateral_at``): 2 cm at 1 m
SIZE_RATIO = 1.6
SPATIAL_PER_SCENE = 4
VISIBLE_MIN_PIXELS = 20
VISIBLE_MIN_AREA_M2 = 0.5e-4
VISIBLE_MIN_SHARE = 0.5
"""The share of an object's projection the image must hold for the object to be a target: KITTI's bound on
truncation (its hardest level ignores objects more than half out of the image)."""


@dataclass
class QueryCase:
    text: str
    kind: str  # "category", "color+category", "spatial", or "absent"
    target_id: int | None
    relation: str | None = None
    group: list[int] = field(default_factory=list)  # ground-truth objects the target phrase names
    reference_id: int | None = None
    pair: tuple[str, str] | None = None  # (colour, category) of a colour+category query's target
    mostly_out: bool = False  # its target is mostly out of the image: reported apart, no target


@dataclass
class Tally:
    hits: dict[str, list[bool]] = field(default_factory=dict)
    box_hits: dict[str, list[bool]] = field(default_factory=dict)
    ious: list[float] = field(default_factory=list)
    false_positives: list[bool] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)
    passes: list[int] = field(default_factory=list)
    queries_per_frame: list[int] = field(default_factory=list)
    relation_hits: dict[str, list[bool]] = field(default_factory=dict)
    stages_ms: dict[str, list[float]] = field(default_factory=dict)
    pair_hits: dict[str, list[bool]] = field(default_factory=dict)
    edge_hits: dict[str, list[bool]] = field(default_factory=dict)

    def add(self, kind: str, hit: bool, center_hit: bool) -> None:
        self.hits.setdefault(kind, []).append(hit)
        self.box_hits.setdefault(kind, []).append(center_hit)


def _num(value: object) -> float:
    """A number from a summary dict (typed ``object`` there)."""
    assert isinstance(value, int | float), value
    return float(value)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


# ------------------------------------------------------------------------------------------------
# Queries from ground truth
# ------------------------------------------------------------------------------------------------


def load_phrasings(path: Path | None) -> dict[str, list[str]] | None:
    if path is None:
        return None
    data = json.loads(Path(path).read_text())
    if not isinstance(data, dict) or not all(isinstance(v, list) and all(isinstance(s, str) for s in v) for v in data.values()):
        raise SystemExit(f"error: {path} must be a JSON object mapping a category to a list of phrasings")
    return data


def _phrase(category: str, color: str, with_color: bool, phrasings: dict[str, list[str]] | None,
            rng: np.random.Generator) -> str:
    if phrasings and phrasings.get(category):
        options = [p for p in phrasings[category] if ("{color}" in p) == with_color]
        if options:
            return options[int(rng.integers(len(options)))].replace("{color}", color)
    return f"{color} {category}" if with_color else category


@dataclass
class GT:
    """Ground truth of one scene object (from the sim, not from the image)."""

    object_id: int
    category: str
    color: str
    center: np.ndarray
    volume: float


@dataclass(frozen=True)
class Visibility:
    """What a frame shows of a scene's objects (:func:`visibility`)."""

    targets: frozenset[int]  # shown enough to be asked for
    mostly_out: frozenset[int]  # shown, but most of the object is out of the image
    specks: frozenset[int] = frozenset()  # in the image, too little of it to be asked for

    @property
    def in_image(self) -> frozenset[int]:
        """Every object with a pixel in the image: what an operator's words about position are judged
        against, since any of them can be the one the detector sees as leftmost or nearest."""
        return self.targets | self.mostly_out | self.specks


def visibility(world: SimWorld, frame: RGBDFrame) -> Visibility:
    """The objects the frame shows: at least ``VISIBLE_MIN_PIXELS`` pixels and ``VISIBLE_MIN_AREA_M2`` of
    surface (each pixel's footprint at its depth, (z / fx) x (z / fy)), so that a speck is no target at
    any resolution (the default camera's 20 pixels are about 1 cm^2; the area bound bites only on sharper
    or nearer cameras). Of those the image's edge cuts, the ones with less than ``VISIBLE_MIN_SHARE`` of
    their projection in the image (``SimWorld.in_frame_shares``, a render of its own, made only then) are
    ``mostly_out``: a sliver of an object is what an operator sees of it there, and a near camera shows
    slivers of many pixels."""
    assert frame.segmentation is not None
    k = frame.intrinsics
    shown, specks = set(), set()
    for o in world.objects:
        sel = frame.segmentation == o.object_id
        if not sel.any():
            continue
        if sel.sum() < VISIBLE_MIN_PIXELS:
            specks.add(o.object_id)
            continue
        z = frame.depth[sel].astype(np.float64)
        z = z[np.isfinite(z)]
        if float(np.sum(z * z)) / (k.fx * k.fy) >= VISIBLE_MIN_AREA_M2:
            shown.add(o.object_id)
        else:
            specks.add(o.object_id)
    cut = {i for i in shown if touches_image_edge(frame.segmentation == i)}
    shares = world.in_frame_shares() if cut else {}
    mostly_out = {i for i in cut if shares[i] < VISIBLE_MIN_SHARE}
    return Visibility(frozenset(shown - mostly_out), frozenset(mostly_out), frozenset(specks))


def visible_ids(world: SimWorld, frame: RGBDFrame) -> set[int]:
    """The objects that are targets in this frame (:func:`visibility`)."""
    return set(visibility(world, frame).targets)


def ground_truth(world: SimWorld, frame: RGBDFrame, targets: frozenset[int] | None = None) -> dict[int, GT]:
    """Every target of the frame (``targets``, else :func:`visible_ids`) with its true centre (the sim's AABB
    centre) and its catalog volume. (The median of the visible surface is not the centre: a tall cylinder's
    visible face sits centimetres nearer the camera than its middle.)"""
    out = {}
    seen = visible_ids(world, frame) if targets is None else targets
    for o in world.objects:
        if o.object_id not in seen:
            continue
        lo, hi = world.object_aabb(o.object_id)
        center = (np.asarray(lo, dtype=np.float64) + np.asarray(hi, dtype=np.float64)) / 2.0
        out[o.object_id] = GT(o.object_id, o.entry.category, o.entry.color, center, float(np.prod(o.entry.dims_m)))
    return out


def _spatial_cases(gts: dict[int, GT], cam: np.ndarray, rng: np.random.Generator,
                   askable: frozenset[int] | None = None) -> list[QueryCase]:
    """Spatial queries with one clear answer (margins: 2 cm in depth and gaps, 0.02 in the lateral bearing's
    tangent (2 cm at 1 m), 1.6x in volume). Positions are the
    words' own definitions (``perception.spatial.lateral_at`` / ``depth_at``: image columns, and depth on
    the table towards the image's top edge) applied to the true centres, so any camera pose is judged by
    what its image shows. ``gts`` is every object in the image and ``askable`` (default: all of them) the
    ones that may be an answer or a reference: a speck at the image's left edge makes "the leftmost object"
    a question with no clear answer, so the case is not asked."""
    askable = frozenset(gts) if askable is None else askable
    lat = {i: lateral_at(g.center, cam) for i, g in gts.items()}
    dist = {i: depth_at(g.center, cam) for i, g in gts.items()}
    vol = {i: g.volume for i, g in gts.items()}
    cats = [g.category for g in gts.values()]
    groups: list[tuple[str, list[int]]] = [("object", sorted(gts))]
    for color in sorted({g.color for g in gts.values()}):
        members = sorted(i for i, g in gts.items() if g.color == color)
        if len(members) >= 2:
            groups.append((f"{color} object", members))
    refs = [i for i, g in gts.items() if cats.count(g.category) == 1 and i in askable]
    cases: list[QueryCase] = []

    def clear(order: list[int], key: dict[int, float], k: int, margin: float, ratio: bool = False) -> bool:
        vals = [key[i] for i in order]
        for j in (k - 1, k + 1):
            if 0 <= j < len(vals):
                a, b = vals[k], vals[j]
                if ratio and max(a, b) / max(min(a, b), 1e-9) < margin:
                    return False
                if not ratio and abs(a - b) < margin:
                    return False
        return True

    for phrase, members in groups:
        if len(members) < 2:
            continue
        for rel, key, sign, margin, ratio, templates in (
            ("leftmost", lat, 1, LATERAL_MARGIN, False, ["the leftmost {p}", "the {p} on the left"]),
            ("rightmost", lat, -1, LATERAL_MARGIN, False, ["the rightmost {p}", "the {p} on the right"]),
            ("nearest", dist, 1, POS_MARGIN_M, False, ["the nearest {p}", "the {p} closest to the camera"]),
            ("farthest", dist, -1, POS_MARGIN_M, False, ["the farthest {p}", "the furthest {p}"]),
            ("largest", vol, -1, SIZE_RATIO, True, ["the largest {p}", "the biggest {p}"]),
            ("smallest", vol, 1, SIZE_RATIO, True, ["the smallest {p}", "the tiniest {p}"]),
        ):
            order = sorted(members, key=lambda i: sign * key[i])
            if order[0] in askable and clear(order, key, 0, margin, ratio):
                t = templates[int(rng.integers(len(templates)))].format(p=phrase)
                cases.append(QueryCase(t, "spatial", order[0], rel, members))
            if (len(members) >= 3 and rel in ("leftmost", "rightmost") and order[1] in askable
                    and clear(order, key, 1, margin)):
                side = "left" if rel == "leftmost" else "right"
                cases.append(QueryCase(f"the second {phrase} from the {side}", "spatial", order[1], f"2nd {rel}", members))
        for r in refs:
            others = [i for i in members if i != r]
            ref_name = gts[r].category
            ctr = gts[r].center[:2]
            gap = {i: float(np.linalg.norm(gts[i].center[:2] - ctr)) for i in others}
            for rel, side in (("left_of", -1), ("right_of", 1), ("next_to", 0)):
                if side and any(abs(lat[i] - lat[r]) < LATERAL_MARGIN for i in others):
                    continue
                pool = [i for i in others if side == 0 or side * (lat[i] - lat[r]) > 0]
                if not pool:
                    continue
                order = sorted(pool, key=lambda i: gap[i])
                if order[0] not in askable or not clear(order, gap, 0, POS_MARGIN_M):
                    continue
                words = {"left_of": "left of", "right_of": "to the right of", "next_to": "next to"}[rel]
                cases.append(QueryCase(f"the {phrase} {words} the {ref_name}", "spatial", order[0], rel, members, r))
    if len(cases) > SPATIAL_PER_SCENE:
        pick = rng.choice(len(cases), SPATIAL_PER_SCENE, replace=False)
        cases = [cases[int(i)] for i in sorted(pick)]
    return cases


def build_cases(world: SimWorld, frame: RGBDFrame, rng: np.random.Generator,
                phrasings: dict[str, list[str]] | None = None) -> list[QueryCase]:
    objects = world.objects
    cases: list[QueryCase] = []
    present = {(o.entry.color, o.entry.category) for o in objects}
    seen = visibility(world, frame)
    for obj in objects:
        # Out of this camera's view: no target (still counts as present). Mostly out of it: asked for
        # all the same, and reported apart (the same cases, in the same order, as when it was a target).
        mostly_out = obj.object_id in seen.mostly_out
        if obj.object_id not in seen.targets and not mostly_out:
            continue
        same_category = [o for o in objects if o.entry.category == obj.entry.category]
        if len(same_category) == 1:
            cases.append(QueryCase(_phrase(obj.entry.category, obj.entry.color, False, phrasings, rng), "category", obj.object_id,
                                   mostly_out=mostly_out))
        same_pair = [o for o in same_category if o.entry.color == obj.entry.color]
        if len(same_pair) == 1:
            cases.append(
                QueryCase(
                    _phrase(obj.entry.category, obj.entry.color, True, phrasings, rng),
                    "color+category",
                    obj.object_id,
                    pair=(obj.entry.color, obj.entry.category),
                    mostly_out=mostly_out,
                )
            )
    # Every object in the image stands in the relations (the detector may see it too); a case whose target
    # or reference is mostly out of the image is reported apart.
    gts = ground_truth(world, frame, seen.in_image)
    cases += [replace(c, mostly_out=c.target_id in seen.mostly_out or c.reference_id in seen.mostly_out)
              for c in _spatial_cases(gts, frame.cam_to_world, rng, seen.targets | seen.mostly_out)]
    absent = sorted({(e.color, e.category) for e in CATALOG} - present)
    present_categories = {o.entry.category for o in objects}
    absent = [pair for pair in absent if pair[1] not in present_categories]
    if absent:
        color, category = absent[int(rng.integers(len(absent)))]
        cases.append(QueryCase(_phrase(category, color, True, phrasings, rng), "absent", None))
    return cases


# ------------------------------------------------------------------------------------------------
# Scoring
# ------------------------------------------------------------------------------------------------


def relation_case_correct(case: QueryCase, result: DetectionResult, frame: RGBDFrame) -> bool | None:
    """The relation alone, with ground-truth naming (None: a named object has no matching proposal)."""
    def match(object_id: int) -> ObjectProposal | None:
        truth = frame.segmentation == object_id
        best = max(result.proposals, key=lambda p: mask_iou(p.mask, truth), default=None)
        return best if best is not None and mask_iou(best.mask, truth) >= 0.5 else None

    matched = [match(i) for i in case.group]
    cands = [c for c in matched if c is not None]
    ref = match(case.reference_id) if case.reference_id is not None else None
    if len(cands) < len(matched) or (case.reference_id is not None and ref is None):
        return None
    parse = parse_query(case.text)
    res = resolve(cands, parse.structured(), frame.cam_to_world, (lambda _phrase: ref) if ref is not None else None)
    if res.failed or not res.order:
        return False
    return case.group[res.order[0]] == case.target_id


def pair_split(color: str, category: str) -> str:
    """Which split of the embedded model's training a colour x category pair belongs to."""
    if vocab.is_heldout_combo(color, category):
        return "held-out"
    if vocab.is_validation_combo(color, category):
        return "validation"
    return "trained"


def score_frame(tally: Tally, cases: list[QueryCase], results: list[DetectionResult], frame: RGBDFrame) -> None:
    for case, result in zip(cases, results, strict=True):
        top = result.best
        if case.target_id is None:
            tally.false_positives.append(top is not None)
            continue
        truth = frame.segmentation == case.target_id
        iou = mask_iou(top.proposal.mask, truth) if top is not None else 0.0
        if case.mostly_out:  # no target: its hits count only here
            tally.edge_hits.setdefault("mostly_out", []).append(iou >= 0.5)
            continue
        box_hit = False
        if top is not None and truth.any():
            x0, y0, x1, y1 = top.proposal.box_xyxy
            ty, tx = (float(c.mean()) for c in np.nonzero(truth))
            box_hit = bool(x0 <= tx < x1 and y0 <= ty < y1)
        tally.add(case.kind, iou >= 0.5, box_hit)
        tally.edge_hits.setdefault("cut" if touches_image_edge(truth) else "in_view", []).append(iou >= 0.5)
        if case.pair is not None:
            tally.pair_hits.setdefault(pair_split(*case.pair), []).append(iou >= 0.5)
        if case.kind != "spatial":
            tally.ious.append(max((mask_iou(p.mask, truth) for p in result.proposals), default=0.0))
        else:
            ok = relation_case_correct(case, result, frame)
            tally.relation_hits.setdefault("resolved" if ok is not None else "unresolved", []).append(bool(ok))


def _with_mostly_out(hits: list[bool], tally: Tally) -> float | None:
    """Grounding top-1 over the targets and the queries for objects mostly out of the image together."""
    every = hits + tally.edge_hits.get("mostly_out", [])
    return float(np.mean(every)) if every else None


def summarise(name: str, detector: AnyDetector, tally: Tally, model: str, scenes: int, seed: int) -> dict[str, object]:
    all_hits = [h for hits in tally.hits.values() for h in hits]
    all_box = [h for hits in tally.box_hits.values() for h in hits]
    resolved = tally.relation_hits.get("resolved", [])
    out: dict[str, object] = {
        "detector": name,
        "backend": detector.backend,
        "mode": getattr(detector, "mode", None),
        "model": model,
        "scenes": scenes,
        "seed": seed,
        "queries": len(all_hits),
        "grounding_top1": float(np.mean(all_hits)) if all_hits else None,
        "grounding_top1_with_mostly_out": _with_mostly_out(all_hits, tally),
        "box_hit_top1": float(np.mean(all_box)) if all_box else None,
        "by_kind": {
            kind: {
                "grounding_top1": float(np.mean(h)),
                "box_hit_top1": float(np.mean(tally.box_hits[kind])),
                "queries": len(h),
            }
            for kind, h in sorted(tally.hits.items())
        },
        # colour+category queries split by the embedded model's training pairs (held-out: never trained
        # on nor used to choose anything; validation: not trained on, used for its calibration).
        "color_category_by_pair": {
            split: {"grounding_top1": float(np.mean(h)), "queries": len(h)} for split, h in sorted(tally.pair_hits.items())
        },
        # targets the image's edge cuts (near cameras cut many), targets wholly in view, and the objects
        # mostly out of the image (asked for, no targets)
        "by_image_edge": {
            where: {"grounding_top1": float(np.mean(h)), "queries": len(h)} for where, h in sorted(tally.edge_hits.items())
        },
        "mask_iou_median": float(np.median(tally.ious)) if tally.ious else None,
        "false_positive_rate": float(np.mean(tally.false_positives)) if tally.false_positives else None,
        "absent_queries": len(tally.false_positives),
        "latency_ms_median": float(np.median(tally.latencies_ms)),
        "latency_ms_p90": float(np.percentile(tally.latencies_ms, 90)),
        "queries_per_frame_mean": float(np.mean(tally.queries_per_frame)),
        "encoder_passes_per_frame": float(np.median(tally.passes)),
        "stage_ms_median": {k: float(np.median(v)) for k, v in sorted(tally.stages_ms.items())},
        "spatial_relation_accuracy": float(np.mean(resolved)) if resolved else None,
        "spatial_relation_cases": len(resolved),
        "spatial_relation_unresolved": len(tally.relation_hits.get("unresolved", [])),
        "threshold": detector.threshold,
    }
    return out


def touching_iou_median() -> dict[str, object]:
    """Proposal mask IoU on crafted ray-cast scenes of touching objects (not rendered by the sim)."""
    from perception.proposals import propose_objects
    from sim.synthetic import SyntheticObject as S
    from sim.synthetic import render_scene

    scenes = [
        [S.on_table("box", (0.0, 0.0), (0.05, 0.05, 0.05), (200, 30, 30)), S.on_table("box", (0.05, 0.0), (0.05, 0.05, 0.05), (30, 30, 200))],
        [S.on_table("box", (0.0, 0.0), (0.06, 0.06, 0.04), (200, 30, 30)), S.on_table("cylinder", (0.0, 0.055), (0.05, 0.05, 0.08), (30, 200, 30))],
        [S.on_table("box", (-0.05, 0.0), (0.05, 0.05, 0.05), (200, 30, 30)), S.on_table("sphere", (0.0, 0.0), (0.05, 0.05, 0.05), (30, 200, 30)),
         S.on_table("cylinder", (0.05, 0.0), (0.05, 0.05, 0.07), (30, 30, 200))],
        [S.on_table("box", (0.0, 0.0), (0.08, 0.08, 0.03), (220, 200, 30)), S.on_table("sphere", (0.065, 0.0), (0.05, 0.05, 0.05), (30, 30, 200))],
        [S.on_table("box", (-0.1, 0.05), (0.05, 0.03, 0.06), (230, 120, 20), yaw=0.4), S.on_table("box", (-0.1, 0.09), (0.05, 0.05, 0.03), (120, 40, 160)),
         S.on_table("cylinder", (0.12, -0.05), (0.06, 0.06, 0.05), (30, 180, 40)), S.on_table("cylinder", (0.12, 0.008), (0.05, 0.05, 0.09), (240, 240, 240))],
    ]
    ious = []
    for objs in scenes:
        frame, masks = render_scene(objs)
        props = propose_objects(frame).proposals
        ious += [max((mask_iou(p.mask, m) for p in props), default=0.0) for m in masks]
    return {"touching_mask_iou_median": float(np.median(ious)), "touching_mask_iou_min": float(np.min(ious)), "touching_objects": len(ious)}


# ------------------------------------------------------------------------------------------------
# Run
# ------------------------------------------------------------------------------------------------


def _autocast(precision: str, model: str) -> Any:
    import torch

    if precision == "fp32":
        return None
    if precision == "bf16":
        return torch.bfloat16
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    return torch.bfloat16 if ("amx_bf16" in flags or "avx512_bf16" in flags or torch.cuda.is_available()) else None


def build_detector(name: DetectorName, encoder: Any, args: argparse.Namespace) -> AnyDetector:
    """Our detector (regions and fixture masking come per frame from the pick pipeline), or the
    seed's sliding window (regions set per frame, see ``run``)."""
    if name == "proposals":
        return Detector(encoder, threshold=args.threshold, clahe=args.clahe, white_balance=not args.no_white_balance)
    if name == "sliding-window":
        return SlidingWindowDetector(encoder, threshold=args.threshold, mode=args.sw_mode, clahe=args.clahe)
    raise SystemExit(f"error: unknown detector {name!r} (available: {', '.join(DETECTORS)})")


def frame_detection(
    detector: AnyDetector, world: SimWorld, frame: RGBDFrame, queries: list[str]
) -> Callable[[], list[DetectionResult]]:
    """One call that answers all of a frame's queries. Ours runs through the console's pick
    pipeline over the scene's cell (``PickPipeline.detect_many``: fixtures masked out of the
    proposals, the cell's named regions), so the benchmark measures what the operator runs. The
    seed's sliding window has no proposals to mask; it gets the cell's regions the same way."""
    if isinstance(detector, Detector):
        pipeline = PickPipeline(world, detector)
        return lambda: pipeline.detect_many(frame, queries)
    detector.regions.update(world.named_regions())
    return lambda: detector.detect_many(frame, queries)


def answer_frame(tally: Tally, detector: AnyDetector, world: SimWorld, frame: RGBDFrame, cases: list[QueryCase]) -> None:
    """One timed ``detect_many`` over the frame's queries, scored into ``tally``."""
    detect = frame_detection(detector, world, frame, [c.text for c in cases])
    started = time.perf_counter()
    results = detect()
    tally.latencies_ms.append((time.perf_counter() - started) * 1000.0)
    tally.passes.append(results[0].encoder_passes if results else 0)
    tally.queries_per_frame.append(len(cases))
    if results:
        for stage, ms in results[0].timings_ms.items():
            if stage in ("proposals", "windows", "encode"):
                tally.stages_ms.setdefault(stage, []).append(float(ms))
    score_frame(tally, cases, results, frame)


def parse_camera_arg(text: str) -> list[CameraVariant]:
    """``--camera`` -> the variants (``sim.cameras.parse_cameras``); SystemExit naming the known ones otherwise."""
    try:
        return parse_cameras(text)
    except ValueError as error:
        raise SystemExit(f"error: {error}") from error


def query_rng(seed: int, camera: str) -> np.random.Generator:
    """The stream a camera's queries are worded from: the default camera's is the one single-camera runs
    always used (so its results replay), every other camera's its own, keyed by its name."""
    return np.random.default_rng([seed, 1] if camera == "default" else [seed, 1, zlib.crc32(camera.encode())])


def camera_record(config: CameraConfig) -> dict[str, object]:
    """What a result says about its camera: the optics, the light and its pose (cam_to_world, OpenCV)."""
    return {"width": config.width, "height": config.height, "fov_deg": config.fov_deg, "eye": list(config.eye),
            "target": list(config.target), "up": list(config.up), "exposure": config.exposure, "tint": list(config.tint),
            "light_direction": list(config.light_direction),
            "cam_to_world": np.round(camera_pose(config), 6).tolist()}


def parse_noises(text: str) -> list[DepthNoise]:
    """'none,dex' -> the depth noise kinds, in order; SystemExit naming the available ones otherwise."""
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    for k in kinds:
        if k not in DEPTH_NOISE_KINDS:
            raise SystemExit(f"error: unknown depth noise {k!r} (available: {', '.join(DEPTH_NOISE_KINDS)})")
    if not kinds or len(set(kinds)) != len(kinds):
        raise SystemExit(f"error: --depth-noise needs distinct kinds from {', '.join(DEPTH_NOISE_KINDS)}")
    return [check_kind(k) for k in kinds]


def parse_detectors(text: str) -> list[DetectorName]:
    """'proposals,sliding-window' -> the detector names, in order; SystemExit naming the available ones otherwise."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    for n in names:
        if n not in DETECTORS:
            raise SystemExit(f"error: unknown detector {n!r} (available: {', '.join(DETECTORS)})")
    return cast("list[DetectorName]", names)


def run(args: argparse.Namespace) -> dict[str, object]:
    names = parse_detectors(args.detector)
    phrasings = load_phrasings(args.phrasings)
    if args.threads > 0:
        import torch

        torch.set_num_threads(args.threads)
    encoder = make_encoder(args.model, autocast_dtype=_autocast(args.precision, args.model))
    cameras = parse_camera_arg(args.camera)
    # Streams: the scenes depend on the seed only, never on how the queries were worded; each camera
    # words its own queries (what it sees differs) from its own stream, the default camera's being the
    # one a single-camera run has always used.
    rng_scenes = np.random.default_rng(args.seed)
    rngs = {c.name: query_rng(args.seed, c.name) for c in cameras}
    detectors: dict[str, AnyDetector] = {}
    noises = parse_noises(args.depth_noise)
    runs = [(n, c.name, k) for c in cameras for n in names for k in noises]
    tallies = {run: Tally() for run in runs}
    for index in range(args.scenes):
        n_obj = args.objects if args.objects is not None else int(rng_scenes.integers(5, 9))
        cases_of: dict[str, list[QueryCase]] = {}
        for noise in noises:
            # Depth noise seeded per scene (the scene's seed), so a run replays the same noise; with
            # several kinds, each renders the same scene and answers the same queries, back to back.
            world = SimWorld(SceneSpec(seed=args.seed + index, num_objects=n_obj),
                             camera=replace(cameras[0].config, depth_noise=noise, noise_seed=args.seed + index))
            try:
                for cam in cameras:
                    world.camera = replace(cam.config, depth_noise=noise, noise_seed=args.seed + index)
                    # as PickPipeline.observe hands it on: the depth scale checked against the table
                    frame, _ = correct_depth_scale(world.render(), world.table_height)
                    assert frame.segmentation is not None
                    if cam.name not in cases_of:  # noise changes the depth only: the ground truth is the scene's
                        cases_of[cam.name] = build_cases(world, frame, rngs[cam.name], phrasings)
                    for name in names:
                        if name not in detectors:
                            detectors[name] = build_detector(name, encoder, args)
                            frame_detection(detectors[name], world, frame, [c.text for c in cases_of[cam.name]])()  # warm-up
                        answer_frame(tallies[(name, cam.name, noise)], detectors[name], world, frame, cases_of[cam.name])
            finally:
                world.close()
        print(f"[{','.join(names)}/{args.model}] scene {index + 1}/{args.scenes}: "
              + ", ".join(f"{c}: {len(q)} queries" for c, q in cases_of.items()) + "; "
              + ", ".join(f"{n}{'' if len(cameras) == 1 else '/' + c}{'' if len(noises) == 1 else '/' + k} "
                          f"{tallies[(n, c, k)].latencies_ms[-1]:.0f} ms" for n, c, k in runs),
              file=sys.stderr, flush=True)
    results_out = []
    by_name = {c.name: c for c in cameras}
    for n, c, k in runs:
        summary = summarise(n, detectors[n], tallies[(n, c, k)], args.model, args.scenes, args.seed)
        summary["depth_noise"] = k
        summary["camera"] = c
        summary["camera_config"] = camera_record(by_name[c].config)
        results_out.append(summary)
    payload: dict[str, object] = {
        "command": "python -m benchmarks.detect " + " ".join(sys.argv[1:] if args.argv is None else args.argv),
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "torch_threads": __import__("torch").get_num_threads(),
            "omp_threads": os.environ.get("OMP_NUM_THREADS"),
            "load_average_1min": os.getloadavg()[0],
        },
        "precision_ours": str(getattr(encoder, "autocast_dtype", None)),
        "clahe": bool(args.clahe),
        "white_balance": not args.no_white_balance,
        "depth_noise": args.depth_noise,
        "camera": args.camera,
        "results": results_out,
    }
    if len(noises) > 1 and "none" in noises:
        # Same scenes and queries, each noisy frame answered right after the noise-free one: the
        # per-scene ratio is the least load-sensitive latency comparison on a shared machine.
        ratios: dict[str, dict[str, float]] = {}
        for n in names:
            base = tallies[(n, cameras[0].name, "none")].latencies_ms
            for k in noises:
                if k == "none":
                    continue
                lat = tallies[(n, cameras[0].name, k)].latencies_ms
                ratios[f"{n}/{k}"] = {
                    "latency_median_ratio": float(np.median(lat) / max(np.median(base), 1e-9)),
                    "latency_paired_ratio_median": float(np.median(np.asarray(lat) / np.maximum(np.asarray(base), 1e-9))),
                }
        payload["latency_vs_noise_free"] = ratios
    if "proposals" in names and "sliding-window" in names:
        ours = next(r for r in results_out if r["detector"] == "proposals" and r["depth_noise"] == noises[0])
        base = next(r for r in results_out if r["detector"] == "sliding-window" and r["depth_noise"] == noises[0]
                    and r["camera"] == ours["camera"])
        payload["speedup"] = _num(base["latency_ms_median"]) / max(_num(ours["latency_ms_median"]), 1e-9)
        payload["speedup_p90"] = _num(base["latency_ms_p90"]) / max(_num(ours["latency_ms_p90"]), 1e-9)
        if ours["grounding_top1"] is not None and base["grounding_top1"] is not None:
            payload["grounding_top1_gain"] = _num(ours["grounding_top1"]) - _num(base["grounding_top1"])
    if "proposals" in names and not args.no_touching:
        payload["proposals_touching"] = touching_iou_median()
    return payload


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.detect", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=None, help="objects per scene (default: 5-8 at random)")
    parser.add_argument("--detector", default="proposals", help="comma-separated: proposals, sliding-window")
    parser.add_argument("--model", default="attributes", help="embedded, attributes, random:vit-b32, random:tiny, a CLIP id or dir")
    parser.add_argument("--phrasings", type=Path, default=None, help="JSON: category -> phrasings with {color}")
    parser.add_argument("--clahe", action="store_true", help="CLAHE contrast normalisation before encoding (both detectors)")
    parser.add_argument("--no-white-balance", action="store_true",
                        help="our detector without the table-referenced exposure and white balance (perception.white_balance)")
    parser.add_argument("--threshold", type=float, default=None, help="override the detectors' default threshold")
    parser.add_argument("--sw-mode", choices=("seed", "batched"), default="seed",
                        help="sliding window: one fp32 window per pass as the seed (default) or batched")
    parser.add_argument("--precision", choices=("auto", "fp32", "bf16"), default="auto",
                        help="the encoder's autocast for our detector (auto: bf16 where the CPU has AMX/AVX512-bf16); "
                             "the seed-mode sliding window always runs fp32")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads for both detectors (0: torch's default, one per core)")
    parser.add_argument("--depth-noise", default="none",
                        help="the sim camera's depth noise, comma-separated for several in one run: "
                             f"{', '.join(DEPTH_NOISE_KINDS)} (sim.noise; seeded per scene by the scene's seed; "
                             "several kinds render each scene once per kind and answer the same queries)")
    parser.add_argument("--camera", default="default",
                        help=f"comma-separated camera variants, each reported as its own result: {', '.join(NAMED_CAMERAS)}, "
                             "random:N (N held-out random poses), random-tune:N (the tuning split's), or one of them "
                             "by its reported name, e.g. random-4 (sim.cameras)")
    parser.add_argument("--no-touching", action="store_true", help="skip the crafted touching-objects proposal check")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    args.argv = argv
    payload = run(args)
    write_report(payload, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
