"""OWLv2 backend plumbing with a tiny random checkpoint written by the test (no downloads)."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from baselines.sliding_window import SlidingWindowDetector
from perception import Detector, ModelLoadError, make_encoder
from perception.models.base import CalibratedScorer, DefaultThreshold, FrameLevelDetector
from perception.models.owl import OwlEncoder, box_iou_matrix
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene
from tests.support.models import build_tiny_owl

SCENE = [
    Obj.on_table("box", (-0.1, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),
    Obj.on_table("cylinder", (0.1, 0.05), (0.05, 0.05, 0.08), (30, 40, 220)),
]


@pytest.fixture(scope="module")
def owl_dir(tmp_path_factory):
    return build_tiny_owl(tmp_path_factory.mktemp("tiny-owl"))


@pytest.fixture(scope="module")
def frame():
    return render_scene(SCENE)[0]


def test_checkpoint_has_all_parts_and_loads_offline(owl_dir):
    for name in ("config.json", "preprocessor_config.json", "vocab.json", "merges.txt"):
        assert (owl_dir / name).is_file(), name
    enc = make_encoder(str(owl_dir))  # recognised as OWLv2 from its config
    assert isinstance(enc, OwlEncoder) and enc.name.startswith("owlv2:")
    assert isinstance(enc, FrameLevelDetector) and isinstance(enc, DefaultThreshold)
    assert not isinstance(enc, CalibratedScorer) and Detector(enc).calibrated
    assert isinstance(make_encoder(f"owl:{owl_dir}"), OwlEncoder)


def test_missing_owl_dir_is_a_clear_error(tmp_path):
    with pytest.raises(ModelLoadError, match="does not exist"):
        OwlEncoder(str(tmp_path / "nope"), local_files_only=True)
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelLoadError, match=r"config\.json"):
        OwlEncoder(str(tmp_path / "empty"), local_files_only=True)


def test_one_image_pass_per_frame_boxes_in_pixels_and_cached_text(owl_dir, frame):
    enc = OwlEncoder(str(owl_dir), local_files_only=True)
    det = Detector(enc)
    assert det.threshold == enc.default_threshold
    results = det.detect_many(frame, ["red cube", "blue cylinder", "the leftmost cube"])
    assert enc.image_forward_calls == 1 and results[0].encoder_passes == 1
    assert len(results[0].all_scores) == len(results[0].proposals) == len(SCENE)
    state = det.prepare(frame).features
    n_patches = (enc.image_size // 8) ** 2
    assert state.boxes_xyxy.shape == (n_patches, 4) and state.objectness.shape == (n_patches,)
    h, w = frame.rgb.shape[:2]
    assert (state.boxes_xyxy[:, [0, 2]] <= w).all() and (state.boxes_xyxy[:, [1, 3]] <= h).all()
    calls = enc.text_forward_calls
    enc.embed_texts(["red cube", "blue cylinder"])
    assert enc.text_forward_calls == calls and enc.text_cache_hits >= 2
    e = enc.embed_texts(["a", "bb"])
    np.testing.assert_allclose(np.linalg.norm(e, axis=1), 1.0, atol=1e-5)


def test_proposals_take_the_score_of_matching_owl_boxes(owl_dir, frame):
    enc = OwlEncoder(str(owl_dir), local_files_only=True)
    det = Detector(enc, threshold=0.0)
    prepared = det.prepare(frame)
    pset, state = prepared.proposals, prepared.features
    box_scores = enc.box_scores(state, "red cube")
    # put OWL box 3 exactly on proposal 0's box and every other box far away
    state.boxes_xyxy[:] = [0, 0, 1, 1]
    state.boxes_xyxy[3] = pset.proposals[0].box_xyxy
    scores, iou = enc.proposal_scores(state, "red cube")
    assert scores[0] == pytest.approx(box_scores[3]) and iou[0] == pytest.approx(1.0)
    assert scores[1] == 0.0
    assert box_iou_matrix(np.zeros((0, 4)), np.ones((2, 4))).shape == (0, 2)


def test_owl_crops_work_in_the_sliding_window(owl_dir, frame):
    enc = OwlEncoder(str(owl_dir), local_files_only=True)
    r = SlidingWindowDetector(enc, mode="batched", threshold=0.0).detect(frame, "cube")
    assert len(r.proposals) == 18 and r.encoder_passes == 1
