"""AttributeEncoder (colour/size/shape words + frozen MiniLM) and the Detector on crafted frames."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import subprocess
import sys

import numpy as np
import pytest

from perception import (
    AttributeEncoder,
    Detector,
    MiniLMTextEncoder,
    QueryError,
    describe_proposal,
    make_encoder,
    name_color,
    propose_objects,
)
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene

SCENE = [
    Obj.on_table("box", (-0.15, 0.0), (0.05, 0.05, 0.05), (220, 30, 30), yaw=0.3),
    Obj.on_table("box", (0.0, 0.06), (0.05, 0.05, 0.05), (30, 40, 210)),
    Obj.on_table("cylinder", (0.15, 0.0), (0.05, 0.05, 0.10), (30, 180, 40)),
    Obj.on_table("sphere", (0.05, -0.12), (0.05, 0.05, 0.05), (230, 220, 40)),
    Obj.on_table("box", (-0.12, 0.16), (0.03, 0.03, 0.03), (220, 30, 30)),
]


@pytest.fixture(scope="module")
def encoder():
    return AttributeEncoder(MiniLMTextEncoder())


@pytest.fixture(scope="module")
def scene():
    return render_scene(SCENE)


@pytest.mark.parametrize(
    "name, rgb",
    [
        ("red", (255, 0, 0)), ("red", (200, 30, 30)), ("green", (30, 180, 40)), ("blue", (30, 40, 210)),
        ("yellow", (240, 220, 20)), ("orange", (255, 128, 0)), ("purple", (128, 0, 200)),
        ("white", (240, 240, 240)), ("black", (20, 20, 20)), ("brown", (140, 90, 43)),
        ("gray", (128, 128, 128)), ("pink", (255, 150, 200)),
    ],
)
def test_name_color_under_flat_shading(name, rgb):
    # Faces of a flat-shaded primitive: the same albedo at several light levels, plus a dark rim.
    shades = np.repeat(np.array([0.45, 0.6, 0.8, 0.92, 0.97]), 40)
    px = np.clip(np.asarray(rgb, float)[None] * shades[:, None], 0, 255).astype(np.uint8)
    assert name_color(px) == name


def test_name_color_only_names_palette_colours():
    from core.vocabulary import COLORS

    levels = range(0, 256, 17)
    names = {name_color(np.tile([r, g, b], (20, 1)).astype(np.uint8)) for r in levels for g in levels for b in levels}
    names.add(name_color(np.zeros((0, 3), np.uint8)))
    assert names == set(COLORS)


def test_descriptions_from_measured_facts(scene):
    frame, _ = scene
    props = propose_objects(frame).proposals
    heads = sorted(describe_proposal(p)[0] for p in props)
    assert any("red cube" in h for h in heads) and any("blue cube" in h for h in heads)
    assert any("green cylinder" in h for h in heads) and any("yellow ball" in h for h in heads)
    assert any(h.startswith("a small red") for h in heads)


def test_embeddings_normalised(encoder, scene):
    frame, _ = scene
    from perception import make_crops

    crops = make_crops(frame, propose_objects(frame).proposals)
    emb = encoder.embed_crops(crops)
    assert emb.shape == (len(SCENE), 384) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    t = encoder.embed_texts(["red cube"])
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    # crop masks dim the background to ~30%
    c = crops[0]
    assert c.rgb.shape[:2] == c.mask.shape and c.mask.any() and (~c.mask).any()


def _gt_id(frame, det):
    ids, counts = np.unique(frame.segmentation[det.proposal.mask], return_counts=True)
    return int(ids[np.argmax(counts)])


@pytest.mark.parametrize(
    "query, gt",
    [("red cube", 0), ("the blue block", 1), ("green cylinder", 2), ("yellow ball", 3), ("a small red cube", 4)],
)
def test_detector_ranks_the_named_object_first(encoder, scene, query, gt):
    frame, _ = scene
    r = Detector(encoder).detect(frame, query)
    assert r.best is not None and _gt_id(frame, r.best) == gt, [(d.similarity, _gt_id(frame, d)) for d in r.all_scores]
    assert len(r.all_scores) == len(SCENE)
    assert all(0.0 <= d.score <= 1.0 for d in r.all_scores)
    assert [d.score for d in r.detections] == sorted((d.score for d in r.detections), reverse=True) or r.parse.relations
    assert r.backend.startswith("attributes") and {"proposals", "encode", "total"} <= set(r.timings_ms)


def test_relations_rerank(encoder, scene):
    frame, _ = scene
    det = Detector(encoder, threshold=0.3)
    left, right, small, large = det.detect_many(
        frame, ["the leftmost red cube", "the rightmost red cube", "the smallest red cube", "the largest red cube"]
    )
    assert _gt_id(frame, left.best) == 0 and _gt_id(frame, right.best) == 4
    assert _gt_id(frame, small.best) == 4 and _gt_id(frame, large.best) == 0


def test_repeated_query_costs_no_text_forward(encoder, scene):
    frame, _ = scene
    det = Detector(encoder)
    det.detect(frame, "green cylinder")
    before = encoder.text.forward_calls
    det.detect(frame, "green cylinder")
    assert encoder.text.forward_calls == before


def test_detector_rejects_bad_queries_and_empty_frames(encoder, scene):
    frame, _ = scene
    det = Detector(encoder)
    with pytest.raises(QueryError):
        det.detect(frame, "   ")
    with pytest.raises(QueryError, match="200"):
        det.detect(frame, "x" * 10_000)
    empty, _ = render_scene([], width=320, height=240)
    r = det.detect(empty, "red cube")
    assert r.detections == [] and r.best is None and r.all_scores == []


def test_make_encoder_attributes():
    assert isinstance(make_encoder("attributes"), AttributeEncoder)


def test_perception_never_imports_pybullet_or_viser():
    code = (
        "import sys, perception; "
        "import perception.detector, perception.models, perception.models.attributes, perception.models.clip, "
        "perception.models.owl, perception.proposals; "
        "bad = [m for m in ('pybullet', 'viser') if m in sys.modules]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
