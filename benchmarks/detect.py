"""Grounding benchmark: how often the top detection for a ground-truth query is the right object.

    python -m benchmarks.detect --scenes 20 --seed 1000 --model attributes --json runs/detect.json

Renders seeded scenes, asks one query per object built from its ground truth (category, or colour +
category), and scores the top detection against the sim's segmentation (IoU >= 0.5). Queries naming
an absent category/colour pair measure false positives. Rendering is excluded from latency.
Output is JSON (also printed), one record per detector.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from perception import Detector, make_encoder
from sim import CATALOG, SceneSpec, SimWorld


@dataclass
class QueryCase:
    text: str
    kind: str  # "category", "color+category", or "absent"
    target_id: int | None


@dataclass
class Tally:
    hits: dict[str, list[bool]] = field(default_factory=dict)
    ious: list[float] = field(default_factory=list)
    false_positives: list[bool] = field(default_factory=list)
    latencies_ms: list[float] = field(default_factory=list)

    def add_hit(self, kind: str, hit: bool) -> None:
        self.hits.setdefault(kind, []).append(hit)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def build_cases(world: SimWorld, rng: np.random.Generator) -> list[QueryCase]:
    objects = world.objects
    cases: list[QueryCase] = []
    present = {(o.entry.color, o.entry.category) for o in objects}
    for obj in objects:
        same_category = [o for o in objects if o.entry.category == obj.entry.category]
        if len(same_category) == 1:
            cases.append(QueryCase(obj.entry.category, "category", obj.object_id))
        same_pair = [o for o in same_category if o.entry.color == obj.entry.color]
        if len(same_pair) == 1:
            cases.append(QueryCase(f"{obj.entry.color} {obj.entry.category}", "color+category", obj.object_id))
    absent = sorted({(e.color, e.category) for e in CATALOG} - present)
    present_categories = {o.entry.category for o in objects}
    absent = [pair for pair in absent if pair[1] not in present_categories]
    if absent:
        color, category = absent[int(rng.integers(len(absent)))]
        cases.append(QueryCase(f"{color} {category}", "absent", None))
    return cases


def run(detector_name: str, model: str, scenes: int, seed: int, objects: int | None) -> dict[str, object]:
    if detector_name != "proposals":
        raise SystemExit(f"error: detector '{detector_name}' is not implemented yet (available: proposals)")
    detector = Detector(make_encoder(model))
    rng = np.random.default_rng(seed)
    tally = Tally()
    for index in range(scenes):
        n = objects if objects is not None else int(rng.integers(5, 9))
        world = SimWorld(SceneSpec(seed=seed + index, num_objects=n))
        try:
            frame = world.render()
            assert frame.segmentation is not None
            for case in build_cases(world, rng):
                started = time.perf_counter()
                result = detector.detect(frame, case.text)
                tally.latencies_ms.append((time.perf_counter() - started) * 1000.0)
                top = result.best
                if case.target_id is None:
                    tally.false_positives.append(top is not None)
                    continue
                truth = frame.segmentation == case.target_id
                iou = mask_iou(top.proposal.mask, truth) if top is not None else 0.0
                tally.add_hit(case.kind, iou >= 0.5)
                best_iou = max((mask_iou(p.mask, truth) for p in result.proposals), default=0.0)
                tally.ious.append(best_iou)
        finally:
            world.close()
        print(f"[{detector_name}/{model}] scene {index + 1}/{scenes}", file=sys.stderr, flush=True)
    all_hits = [h for hits in tally.hits.values() for h in hits]
    return {
        "detector": detector_name,
        "model": model,
        "scenes": scenes,
        "seed": seed,
        "queries": len(all_hits),
        "grounding_top1": float(np.mean(all_hits)) if all_hits else None,
        "by_kind": {kind: {"grounding_top1": float(np.mean(h)), "queries": len(h)} for kind, h in tally.hits.items()},
        "mask_iou_median": float(np.median(tally.ious)) if tally.ious else None,
        "false_positive_rate": float(np.mean(tally.false_positives)) if tally.false_positives else None,
        "absent_queries": len(tally.false_positives),
        "latency_ms_median": float(np.median(tally.latencies_ms)),
        "latency_ms_p90": float(np.percentile(tally.latencies_ms, 90)),
        "threshold": detector.threshold,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.detect", description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000, help="first scene seed (scenes use seed, seed+1, ...)")
    parser.add_argument("--objects", type=int, default=None, help="objects per scene (default: 5-8 at random)")
    parser.add_argument("--detector", default="proposals", help="comma-separated: proposals")
    parser.add_argument("--model", default="attributes")
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    results = [run(name.strip(), args.model, args.scenes, args.seed, args.objects) for name in args.detector.split(",")]
    payload = {"results": results}
    text = json.dumps(payload, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
