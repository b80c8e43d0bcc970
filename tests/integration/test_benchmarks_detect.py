"""The detection benchmark's plumbing: both detectors, one run, the fields the issue asks for."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from benchmarks import detect as bench

FIELDS = ("grounding_top1", "mask_iou_median", "false_positive_rate", "latency_ms_median", "latency_ms_p90",
          "encoder_passes_per_frame", "by_kind", "spatial_relation_accuracy", "threshold", "queries")


@pytest.fixture(scope="module")
def run_both(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "detect.json"
    phr = out.parent / "phrasings.json"
    phr.write_text(json.dumps({"mug": ["coffee mug", "{color} cup"], "duck": ["rubber duck", "{color} duckie"]}))
    bench.main(["--scenes", "2", "--seed", "1000", "--objects", "6", "--model", "random:tiny",
                "--detector", "proposals,sliding-window", "--phrasings", str(phr), "--json", str(out)])
    return json.loads(out.read_text())


def test_both_detectors_report_every_field_and_speedup(run_both):
    res = {r["detector"]: r for r in run_both["results"]}
    assert set(res) == {"proposals", "sliding-window"}
    for r in res.values():
        for f in FIELDS:
            assert f in r, f
        assert r["queries"] == res["proposals"]["queries"]  # same queries for both
    assert res["sliding-window"]["encoder_passes_per_frame"] == 18  # the seed: one window per pass
    assert res["proposals"]["encoder_passes_per_frame"] == 1  # ours: one batch per frame
    assert run_both["speedup"] == pytest.approx(
        res["sliding-window"]["latency_ms_median"] / res["proposals"]["latency_ms_median"])
    assert 0.85 <= run_both["proposals_touching"]["touching_mask_iou_median"] <= 1.0
    assert res["proposals"]["mask_iou_median"] > 0.85  # geometry, model-independent
    assert res["sliding-window"]["mask_iou_median"] < 0.3  # window-sized boxes
    # colour+category queries split by training pair: the splits partition that kind exactly.
    for r in res.values():
        split = r["color_category_by_pair"]
        assert set(split) <= {"trained", "validation", "held-out"}
        assert sum(v["queries"] for v in split.values()) == r["by_kind"]["color+category"]["queries"]
        # and every target query is either cut by the image's edge or wholly in view
        edge = r["by_image_edge"]
        assert set(edge) <= {"cut", "in_view"} and sum(v["queries"] for v in edge.values()) == r["queries"]


def test_a_mask_reaching_any_image_edge_is_cut() -> None:
    mask = np.zeros((6, 8), dtype=bool)
    mask[2:4, 3:5] = True
    assert not bench.touches_image_edge(mask)
    for edge in ((0, slice(3, 5)), (5, slice(3, 5)), (slice(2, 4), 0), (slice(2, 4), 7)):
        cut = mask.copy()
        cut[edge] = True
        assert bench.touches_image_edge(cut)


def test_objects_mostly_out_of_the_image_are_asked_for_but_no_targets():
    from sim import SceneSpec, SimWorld
    from sim.cameras import parse_cameras

    with SimWorld(SceneSpec(seed=1005, num_objects=7)) as world:
        world.camera = parse_cameras("random-tune-8")[0].config  # near and steep: it cuts objects
        frame = world.render()
        shares = world.in_frame_shares()
        seen = bench.visibility(world, frame)
        cases = bench.build_cases(world, frame, np.random.default_rng(0))
        assert bench.visible_ids(world, frame) == set(seen.targets)
    assert frame.segmentation is not None
    assert seen.mostly_out and seen.targets and not seen.mostly_out & seen.targets
    assert all(shares[i] < bench.VISIBLE_MIN_SHARE for i in seen.mostly_out)
    assert all(shares[i] >= bench.VISIBLE_MIN_SHARE for i in seen.targets)
    assert any(bench.touches_image_edge(frame.segmentation == i) for i in seen.targets)  # cut, but mostly in view
    flagged = [c for c in cases if c.mostly_out]
    assert flagged and all({c.target_id, c.reference_id} & seen.mostly_out for c in flagged)
    for c in cases:  # a relation is flagged when its target or its reference is mostly out
        if c.kind == "spatial":
            assert c.mostly_out == (c.target_id in seen.mostly_out or c.reference_id in seen.mostly_out)
        elif c.target_id is not None:
            assert c.mostly_out == (c.target_id in seen.mostly_out)
    # Their answers count only in their own bucket, never among the targets'; the headline has them apart.
    tally = bench.Tally()
    unanswered = [SimpleNamespace(best=None) for _ in flagged]  # no detection cleared the threshold
    bench.score_frame(tally, flagged, unanswered, frame)  # type: ignore[arg-type]
    assert tally.edge_hits == {"mostly_out": [False] * len(flagged)} and not tally.hits
    assert bench._with_mostly_out([True], tally) == pytest.approx(1 / (1 + len(flagged)))


def test_in_frame_shares_measure_how_much_of_each_object_the_edge_cuts_off():
    from sim import SceneSpec, SimWorld
    from sim.cameras import parse_cameras

    with SimWorld(SceneSpec(seed=1005, num_objects=7)) as world:
        world.camera = parse_cameras("random-tune-8")[0].config  # near and steep: it cuts objects
        frame = world.render()
        shares = world.in_frame_shares()
        assert frame.segmentation is not None
        assert set(shares) == {o.object_id for o in world.objects}
        kinds = set()
        cut_ids = []
        for o in world.objects:
            mask = frame.segmentation == o.object_id
            if not mask.any():
                kinds.add("out")
                assert shares[o.object_id] == 0.0
            elif bench.touches_image_edge(mask):
                kinds.add("cut")
                cut_ids.append(o.object_id)
                assert 0.0 < shares[o.object_id] < 0.99
            else:
                kinds.add("in")
                assert shares[o.object_id] > 0.99
        assert kinds == {"out", "cut", "in"}
        # A share is of the object's whole projection: a camera moved back shows all of a cut one.
        world.camera = parse_cameras("default")[0].config
        far = world.in_frame_shares()
    assert cut_ids and all(far[i] > 0.99 for i in cut_ids)


def test_pair_split_names_the_training_splits():
    assert bench.pair_split("yellow", "duck") == "held-out"
    assert bench.pair_split("pink", "duck") == "validation"
    assert bench.pair_split("red", "cube") == "trained"


def test_queries_from_ground_truth_and_phrasings():
    from sim import SceneSpec, SimWorld

    rng = np.random.default_rng(0)
    phrasings = {"mug": ["coffee mug", "{color} cup"]}
    with SimWorld(SceneSpec(seed=1003, num_objects=7)) as world:
        frame = world.render()
        cases = bench.build_cases(world, frame, rng, phrasings)
        cats = {o.object_id: o.entry for o in world.objects}
    kinds = {c.kind for c in cases}
    assert {"category", "color+category", "absent"} <= kinds
    for c in cases:
        if c.kind == "absent":
            continue
        assert c.target_id is not None
        if c.kind == "color+category" and cats[c.target_id].category == "mug":
            assert c.text == f"{cats[c.target_id].color} cup"
        if c.kind == "category" and cats[c.target_id].category == "mug":
            assert c.text == "coffee mug"
        if c.kind == "spatial":
            assert c.target_id in c.group and c.relation
            assert bench.parse_query(c.text).structured(), c.text


def test_unknown_detector_is_refused():
    with pytest.raises(SystemExit, match="unknown detector"):
        bench.main(["--scenes", "1", "--detector", "yolo", "--model", "random:tiny"])


def test_each_camera_is_its_own_result_with_its_pose(tmp_path):
    out = tmp_path / "cams.json"
    bench.main(["--scenes", "1", "--seed", "1000", "--objects", "5", "--model", "random:tiny", "--no-touching",
                "--camera", "default,top-down,low-res", "--json", str(out)])
    res = {r["camera"]: r for r in json.loads(out.read_text())["results"]}
    assert list(res) == ["default", "top-down", "low-res"]
    assert res["low-res"]["camera_config"]["width"] == 424 and res["low-res"]["camera_config"]["height"] == 240
    down = np.asarray(res["top-down"]["camera_config"]["cam_to_world"])
    assert down[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)
    for r in res.values():
        for f in FIELDS:
            assert f in r, f
        assert r["absent_queries"] == 1


def test_a_camera_asks_only_about_the_objects_it_shows():
    from dataclasses import replace

    from sim import CameraConfig, SceneSpec, SimWorld

    # a narrow lens aimed at one corner of the placing region: some objects are out of its view
    with SimWorld(SceneSpec(seed=1003, num_objects=8),
                  camera=replace(CameraConfig(), fov_deg=20.0, target=(0.35, 0.25, 0.0))) as world:
        frame = world.render()
        cases = bench.build_cases(world, frame, np.random.default_rng(0))
        shown = bench.visible_ids(world, frame)
        all_ids = {o.object_id for o in world.objects}
    assert shown and shown < all_ids
    targets = {c.target_id for c in cases if c.target_id is not None}
    assert targets and targets <= shown


def test_an_unknown_camera_is_refused():
    with pytest.raises(SystemExit, match="unknown camera"):
        bench.main(["--scenes", "1", "--camera", "fisheye", "--model", "random:tiny"])


def test_a_speck_in_the_image_is_no_answer_but_stands_in_the_relations(monkeypatch):
    monkeypatch.setattr(bench, "SPATIAL_PER_SCENE", 1000)  # every case, none sampled away
    down = np.eye(4)
    down[:3, :3] = np.diag([1.0, -1.0, -1.0])  # straight down: image columns run along world x
    down[:3, 3] = [0.0, 0.0, 1.0]
    gts = {i: bench.GT(i, category, color, np.array([x, 0.0, 0.02]), 1e-4 * (i + 1))
           for i, (category, color, x) in enumerate([("mug", "red", -0.3), ("duck", "blue", -0.1),
                                                     ("cube", "green", 0.1), ("can", "yellow", 0.3)])}
    speck = 0
    everything = bench._spatial_cases(gts, down, np.random.default_rng(0))
    asked = bench._spatial_cases(gts, down, np.random.default_rng(0), frozenset(gts) - {speck})
    assert any(c.relation == "leftmost" and c.target_id == speck for c in everything)
    assert asked and all(speck not in (c.target_id, c.reference_id) for c in asked)
    assert all(speck in c.group for c in asked)  # the speck is in every group it belongs to
    # "leftmost object" has the speck for its answer: not asked; "the second from the left" still is
    assert not any(c.relation == "leftmost" for c in asked)
    assert any(c.relation == "2nd leftmost" and c.target_id == 1 for c in asked)
    assert any(c.relation == "rightmost" and c.target_id == 3 for c in asked)
