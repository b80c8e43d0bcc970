"""ClipEncoder on a tiny random CLIP checkpoint built offline (tokenizer, image processor, weights)."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import numpy as np
import pytest

from perception import ClipEncoder, Detector, ModelLoadError, make_crops, make_encoder, propose_objects
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene
from tests.support.models import build_tiny_clip

SCENE = [
    Obj.on_table("box", (-0.12, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),
    Obj.on_table("box", (0.0, 0.05), (0.04, 0.04, 0.04), (30, 40, 210)),
    Obj.on_table("cylinder", (0.13, 0.0), (0.05, 0.05, 0.08), (30, 180, 40)),
]


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    return build_tiny_clip(tmp_path_factory.mktemp("tiny_clip"))


@pytest.fixture(scope="module")
def frame():
    return render_scene(SCENE, width=320, height=240)[0]


def test_tiny_clip_checkpoint_has_all_parts(tiny_dir):
    names = {p.name for p in tiny_dir.iterdir()}
    assert {"config.json", "vocab.json", "merges.txt", "preprocessor_config.json"} <= names
    assert (tiny_dir / "merges.txt").read_text().strip() == "#version: 0.2"


def test_crops_batch_in_one_forward_and_normalised(tiny_dir, frame):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    calls = []
    handle = enc.model.vision_model.register_forward_hook(lambda m, i, o: calls.append(i))
    pset = propose_objects(frame)
    crops = make_crops(frame, pset.proposals, size=enc.image_size)
    assert len(crops) == 3 and all(c.rgb.shape == (32, 32, 3) and c.mask.shape == (32, 32) for c in crops)
    emb = enc.embed_crops(crops)
    handle.remove()
    assert len(calls) == 1 and enc.image_forward_calls == 1
    assert emb.shape == (3, 32) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)


def test_clip_capabilities(tiny_dir):
    from perception.models.base import (
        Autocasting,
        CachesTextEmbeddings,
        CalibratedScorer,
        FrameLevelDetector,
        PreferredCropSize,
        ScaledSimilarity,
    )

    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    for proto in (Autocasting, CachesTextEmbeddings, PreferredCropSize, ScaledSimilarity):
        assert isinstance(enc, proto), proto
    assert not isinstance(enc, CalibratedScorer) and not isinstance(enc, FrameLevelDetector)
    assert not Detector(enc).calibrated and Detector(enc).threshold == 0.5


def test_text_embeddings_cached(tiny_dir):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    a = enc.embed_texts(["the red mug", "a blue cube"])
    assert a.shape == (2, 32) and enc.text_forward_calls == 1
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)
    b = enc.embed_texts(["the red mug"])
    assert enc.text_forward_calls == 1 and enc.text_cache_hits == 1
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], a[1])  # the tokenizer really distinguishes texts


def test_bf16_autocast_runs(tiny_dir, frame):
    import torch

    enc = ClipEncoder(str(tiny_dir), local_files_only=True, autocast_dtype=torch.bfloat16)
    crops = make_crops(frame, propose_objects(frame).proposals, size=enc.image_size)
    emb = enc.embed_crops(crops)
    assert emb.dtype == np.float32 and np.isfinite(emb).all()


def test_detector_with_clip_backend(tiny_dir, frame):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    det = Detector(enc, threshold=0.0, relation_pool=0.0)
    results = det.detect_many(frame, ["red cube", "blue cube", "the leftmost cube"])
    assert enc.image_forward_calls == 1
    for r in results:
        assert len(r.all_scores) == 3 and r.backend.startswith("clip:")
        assert all(0.0 <= d.score <= 1.0 for d in r.all_scores)
        assert {"proposals", "encode", "total"} <= set(r.timings_ms)
    left = results[2]
    xs = [d.proposal.box_xyxy[0] for d in left.detections]
    assert left.best is not None and left.best.proposal.box_xyxy[0] == min(xs)


def test_missing_model_dir_is_a_clear_error(tmp_path):
    missing = tmp_path / "no_such_model"
    with pytest.raises(ModelLoadError, match="no_such_model"):
        ClipEncoder(str(missing), local_files_only=True)
    with pytest.raises(ModelLoadError, match="no_such_model"):
        make_encoder(str(missing))
    not_clip = tmp_path / "empty_dir"
    not_clip.mkdir()
    with pytest.raises(ModelLoadError, match="empty_dir"):
        make_encoder(str(not_clip))
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "config.json").write_text("{}")
    with pytest.raises(ModelLoadError, match="broken"):
        make_encoder(str(broken))


def test_make_encoder_random_tiny():
    enc = make_encoder("random:tiny")
    assert isinstance(enc, ClipEncoder) and enc.embed_texts(["x"]).shape == (1, 32)
    with pytest.raises(ModelLoadError):
        make_encoder("random:nope")


def test_low_precision_tower_matches_fp32(tiny_dir, frame):
    import torch

    from perception import Detector, make_crops, propose_objects

    props = propose_objects(frame).proposals
    crops = make_crops(frame, props, size=32)
    ref = ClipEncoder(str(tiny_dir), local_files_only=True).embed_crops(crops)
    enc = ClipEncoder(str(tiny_dir), local_files_only=True, autocast_dtype=torch.bfloat16)
    low = enc.embed_crops(crops)
    assert enc._lowp is not None and enc._lowp[1].embeddings.patch_embedding.weight.dtype == torch.bfloat16
    assert enc.model.vision_model.embeddings.patch_embedding.weight.dtype == torch.float32  # fp32 model untouched
    assert (np.sum(ref * low, axis=1) > 0.98).all()
    words = ["red cube", "a blue mug", "table"]
    t_ref = ClipEncoder(str(tiny_dir), local_files_only=True).embed_texts(words)
    assert (np.sum(t_ref * enc.embed_texts(words), axis=1) > 0.98).all() and enc._lowp_txt is not None
    enc.autocast_dtype = None  # fp32 callers (the seed baseline) get the fp32 tower
    np.testing.assert_allclose(enc.embed_crops(crops), ref, atol=1e-5)
    assert Detector(enc).detect(frame, "cube").proposals
