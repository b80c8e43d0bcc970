"""Perception in the sim's clutter: noisy depth, unseen (random) objects named by colour, size and
position, and words the model does not know. Slow: each case builds pybullet scenes."""

from __future__ import annotations

import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

from dataclasses import replace

import numpy as np
import pytest

from perception import Detector, make_encoder
from perception.depth_scale import correct_depth_scale
from perception.query import UnknownCategoryError
from pipeline import PickPipeline
from sim import CameraConfig, SceneSpec, SimWorld
from sim.noise import DepthNoise
from sim.random_objects import random_object_info
from sim.scene import ObjectSet, SceneKind
from sim.synthetic import mask_iou

pytestmark = pytest.mark.slow

POSITION_MARGIN_M = 0.02
SIZE_RATIO = 1.6


@pytest.fixture(scope="module")
def detector():
    return Detector(make_encoder("embedded"))


def _world(seed: int, kind: SceneKind, noise: DepthNoise, object_set: ObjectSet = "random", objects: int = 5) -> SimWorld:
    return SimWorld(SceneSpec(seed=seed, num_objects=objects, kind=kind, object_set=object_set),
                    camera=CameraConfig(depth_noise=noise, noise_seed=seed))


def _ask(detector: Detector, world: SimWorld, frame, queries: list[str]):
    """The queries as the pick pipeline asks them: the frame's depth scale checked against the table,
    fixtures masked, the cell's regions."""
    frame, _ = correct_depth_scale(frame, world.table_height)
    config = replace(detector.proposal_config, exclude_boxes=world.fixture_boxes())
    return detector.detect_many(frame, queries, proposal_config=config, regions=world.named_regions())


def _unique_best(values: dict[int, float], margin: float, ratio: bool = False) -> int | None:
    """The key with the largest value when it leads the runner-up by ``margin`` (or by that ratio)."""
    order = sorted(values, key=lambda k: -values[k])
    if len(order) < 2:
        return None
    a, b = values[order[0]], values[order[1]]
    ok = (a / max(b, 1e-12) >= margin) if ratio else (a - b >= margin)
    return order[0] if ok else None


def _queries(world: SimWorld, frame) -> list[tuple[str, int]]:
    """(query, object id) for every query the ground truth answers with one clear object."""
    objs = [o for o in world.objects if (frame.segmentation == o.object_id).sum() >= 100]
    out: list[tuple[str, int]] = []
    colours = [o.entry.color for o in objs]
    for o in objs:
        rid = o.entry.random_id
        if colours.count(o.entry.color) == 1 and rid is not None and random_object_info(rid).color_margin >= 10.0:
            out.append((f"the {o.entry.color} object", o.object_id))
    boxes = {o.object_id: world.object_aabb(o.object_id) for o in objs}
    centre = {i: (np.asarray(lo) + np.asarray(hi)) / 2.0 for i, (lo, hi) in boxes.items()}
    cam = np.asarray(frame.cam_to_world)
    tray = world.tray_center
    rules = [
        ("the biggest object", {o.object_id: float(np.prod(o.entry.dims_m)) for o in objs}, SIZE_RATIO, True),
        ("the leftmost object", {i: -float((c - cam[:3, 3]) @ cam[:3, 0]) for i, c in centre.items()}, POSITION_MARGIN_M, False),
        ("the one nearest the tray", {i: -float(np.linalg.norm(c[:2] - tray[:2])) for i, c in centre.items()}, POSITION_MARGIN_M, False),
        ("the topmost object", {i: float(hi[2]) for i, (_, hi) in boxes.items()}, POSITION_MARGIN_M, False),
    ]
    for text, values, margin, ratio in rules:
        winner = _unique_best(values, margin, ratio)
        if winner is not None:
            out.append((text, winner))
    return out


def test_colour_size_and_position_name_unseen_objects(detector):
    hits: dict[str, list[bool]] = {}
    misses = []
    cases: tuple[tuple[SceneKind, DepthNoise, int], ...] = (
        ("spread", "none", 4000), ("spread", "dex", 4001), ("spread", "dex", 4002), ("pile", "dex", 4003), ("pile", "none", 4004)
    )
    for kind, noise, seed in cases:
        world = _world(seed, kind, noise)
        try:
            frame = world.render()
            asked = _queries(world, frame)
            results = _ask(detector, world, frame, [q for q, _ in asked])
            for (text, oid), res in zip(asked, results, strict=True):
                top = res.best
                ok = top is not None and mask_iou(top.proposal.mask, frame.segmentation == oid) >= 0.5
                hits.setdefault(text.split()[1], []).append(ok)
                if not ok:
                    misses.append((kind, noise, seed, text, res.relation_notes))
        finally:
            world.close()
    every = [h for v in hits.values() for h in v]
    assert len(every) >= 20 and len(hits.get("topmost", [])) >= 1
    assert float(np.mean(every)) >= 0.8, (hits, misses)
    colour = [h for k, v in hits.items() if k not in ("biggest", "leftmost", "one", "topmost") for h in v]
    assert float(np.mean(colour)) >= 0.8, (hits, misses)


def test_dex_noise_on_the_sim_camera_adds_no_proposals(detector):
    ious, extra = [], 0
    for seed in (1000, 1001):
        world = _world(seed, "spread", "dex", object_set="catalog", objects=6)
        try:
            pipeline = PickPipeline(world, detector)
            frame = pipeline.observe()
            assert frame.segmentation is not None
            pset = pipeline.propose(frame)
            fixed = detector.prepare(frame, pipeline.proposal_config()).proposals
            truth = [frame.segmentation == o.object_id for o in world.objects if (frame.segmentation == o.object_id).sum() >= 50]
            ious += [max((mask_iou(p.mask, t) for p in fixed.proposals), default=0.0) for t in truth]
            extra += len(fixed.proposals) - len(truth)
            assert fixed.noise_sigma > 0.0 and len(pset.proposals) >= len(truth) - 1
        finally:
            world.close()
    assert float(np.median(ious)) > 0.85 and min(ious) > 0.5, ious
    assert extra <= 1


def test_a_word_the_model_does_not_know_gives_no_detection_and_says_so(detector):
    world = _world(4000, "spread", "none")
    try:
        pipeline = PickPipeline(world, detector)
        frame = world.render()
        with pytest.raises(UnknownCategoryError, match="I don't know what a 'banana' looks like"):
            pipeline.detect(frame, "the banana")
        merged = pipeline.detect(frame, "the purple elephant; the biggest object")
        assert any("'elephant'" in note for note in merged.relation_notes)
        assert all(d.query == "the biggest object" for d in merged.detections) and merged.detections
    finally:
        world.close()


def test_the_detection_benchmark_compares_noise_kinds_on_the_same_scenes(tmp_path):
    from benchmarks import detect as bench

    out = tmp_path / "detect.json"
    bench.main(["--scenes", "1", "--seed", "1000", "--objects", "5", "--model", "random:tiny", "--detector", "proposals",
                "--depth-noise", "none,dex", "--no-touching", "--json", str(out)])
    data = json.loads(out.read_text())
    res = {r["depth_noise"]: r for r in data["results"]}
    assert set(res) == {"none", "dex"} and res["none"]["queries"] == res["dex"]["queries"]
    assert data["latency_vs_noise_free"]["proposals/dex"]["latency_paired_ratio_median"] > 0
    with pytest.raises(SystemExit):
        bench.main(["--depth-noise", "fog"])
