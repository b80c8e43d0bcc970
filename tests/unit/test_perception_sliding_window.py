"""The seed's sliding-window baseline: windows, stride, per-label NMS, seed vs batched passes, any encoder."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from baselines.sliding_window import (
    SEED_COSINE_THRESHOLD,
    SlidingWindowDetector,
    box_iou_xywh,
    nms_per_label,
    window_boxes,
)
from core.detection import DetectionResult
from perception import ClipEncoder, Detector
from perception.detector import clahe_rgb
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene
from tests.support.models import build_tiny_clip

SCENE = [
    Obj.on_table("box", (-0.1, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),
    Obj.on_table("cylinder", (0.1, 0.05), (0.05, 0.05, 0.08), (30, 40, 220)),
]


@pytest.fixture(scope="module")
def tiny_dir(tmp_path_factory):
    return build_tiny_clip(tmp_path_factory.mktemp("tiny-clip"))


@pytest.fixture(scope="module")
def frame():
    return render_scene(SCENE)[0]


def test_seed_windows_for_a_640x480_frame():
    boxes = window_boxes(480, 640)
    assert len(boxes) == 18  # 4 x 3 windows of 224 + 3 x 2 of 336, stride 112
    assert boxes[0] == (0, 0, 224, 224) and boxes[3] == (336, 0, 224, 224) and boxes[11] == (336, 224, 224, 224)
    assert boxes[12] == (0, 0, 336, 336) and boxes[-1] == (224, 112, 336, 336)
    assert all(x + w <= 640 and y + h <= 480 for x, y, w, h in boxes)
    assert len(window_boxes(480, 640, stride=56)) > 18


def test_nms_is_per_label_and_greedy():
    a = ("cube", 0.9, (0, 0, 224, 224), 0)
    b = ("cube", 0.8, (56, 0, 224, 224), 1)  # IoU 0.6 with a -> suppressed
    c = ("cube", 0.7, (336, 0, 224, 224), 2)  # far -> kept
    d = ("ball", 0.6, (0, 0, 224, 224), 3)  # other label -> kept despite overlapping a
    assert box_iou_xywh(a[2], b[2]) > 0.5
    kept = nms_per_label([b, c, a, d])
    assert sorted(k[3] for k in kept) == [0, 2, 3]


def test_seed_mode_one_fp32_window_per_pass_and_batched_mode_agree(tiny_dir, frame):
    import torch

    enc = ClipEncoder(str(tiny_dir), local_files_only=True, autocast_dtype=torch.bfloat16)
    seed = SlidingWindowDetector(enc, mode="seed", threshold=0.0)
    c0 = enc.image_forward_calls
    r_seed = seed.detect_many(frame, ["red cube", "blue cylinder"])
    assert enc.image_forward_calls - c0 == 18 == r_seed[0].encoder_passes  # windows embedded once for both queries
    assert enc.autocast_dtype is torch.bfloat16  # restored after the fp32 seed run
    enc.autocast_dtype = None
    batched = SlidingWindowDetector(enc, mode="batched", threshold=0.0)
    c0 = enc.image_forward_calls
    r_b = batched.detect_many(frame, ["red cube", "blue cylinder"])
    assert enc.image_forward_calls - c0 == 1 == r_b[0].encoder_passes
    s1 = {d.proposal.proposal_id: d.score for d in r_seed[0].all_scores}
    s2 = {d.proposal.proposal_id: d.score for d in r_b[0].all_scores}
    np.testing.assert_allclose([s1[k] for k in sorted(s1)], [s2[k] for k in sorted(s2)], atol=1e-4)


def test_results_are_detection_results_with_window_boxes(tiny_dir, frame):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    det = SlidingWindowDetector(enc, mode="batched", threshold=0.0)
    r = det.detect(frame, "the red cube")
    assert isinstance(r, DetectionResult)
    assert len(r.proposals) == 18 and r.parse.target_phrase == "red cube"
    assert 0 < len(r.detections) <= 18
    scores = [d.score for d in r.detections]
    assert scores == sorted(scores, reverse=True)
    for d in r.detections:  # a window-sized rectangle, the seed's box
        x0, y0, x1, y1 = d.proposal.box_xyxy
        assert (x1 - x0, y1 - y0) in ((224, 224), (336, 336))
        assert d.proposal.mask.sum() == (x1 - x0) * (y1 - y0)
    # NMS: no two kept windows of the label overlap by IoU >= 0.5
    boxes = [(d.proposal.box_xyxy[0], d.proposal.box_xyxy[1], d.proposal.box_xyxy[2] - d.proposal.box_xyxy[0],
              d.proposal.box_xyxy[3] - d.proposal.box_xyxy[1]) for d in r.detections]
    assert all(box_iou_xywh(a, b) < 0.5 for i, a in enumerate(boxes) for b in boxes[i + 1:])
    assert len(r.scene_points) > 0 and (r.scene_segment == -1).all()


def test_cosine_score_uses_the_seed_threshold(tiny_dir, frame):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    det = SlidingWindowDetector(enc, mode="batched", score="cosine")
    assert det.threshold == SEED_COSINE_THRESHOLD
    r = det.detect(frame, "cube")
    assert all(d.score > SEED_COSINE_THRESHOLD for d in r.detections)
    assert all(abs(d.score - d.similarity) < 1e-9 for d in r.all_scores)


class MaskAndExtentEncoder:
    """Stands in for the embedded model: needs the crop mask and the 3D extents."""

    name = "needs-mask-and-extents"
    logit_scale = 10.0
    image_size = 64
    default_threshold = 0.0

    def __init__(self, windows=True):
        self.calls = []
        self.windows = windows

    def embed_texts(self, texts):
        return np.ones((len(texts), 4), np.float32) / 2.0

    def embed_crops(self, crops):
        self.calls.append(len(crops))
        out = []
        for c in crops:
            assert c.rgb.shape == (64, 64, 3) and c.mask.shape == (64, 64) and (c.mask.all() or not self.windows)
            ext = np.asarray(c.proposal.extents)
            assert ext.shape == (3,) and np.isfinite(ext).all() and (ext > 0).all()
            out.append(np.r_[ext, 1.0] / np.linalg.norm(np.r_[ext, 1.0]))
        return np.asarray(out, np.float32)

    def calibrated_scores(self, crop_emb, query):
        return crop_emb[:, 0].astype(np.float64)


def test_works_with_an_encoder_that_needs_mask_and_extents(frame):
    enc = MaskAndExtentEncoder()
    r = SlidingWindowDetector(enc, mode="seed").detect(frame, "red cube")
    assert enc.calls == [1] * 18
    # extents come from the window's valid depth points: windows over the table are wide and flat
    ext = np.array([p.extents for p in r.proposals])
    assert (ext[:, :2] > 0.05).all() and (ext[:, 2] < ext[:, :2].max(axis=1)).all()
    enc.calls.clear()
    SlidingWindowDetector(enc, mode="batched", batch_size=8).detect(frame, "red cube")
    assert enc.calls == [8, 8, 2]


def test_window_without_depth_still_gets_a_proposal(frame):
    from core.frames import RGBDFrame

    nan = RGBDFrame(frame.rgb, np.full_like(frame.depth, np.nan), frame.intrinsics, frame.cam_to_world)
    r = SlidingWindowDetector(MaskAndExtentEncoder(), mode="batched").detect(nan, "cube")
    assert len(r.proposals) == 18 and all(len(p.points) == 0 for p in r.proposals)


def test_clahe_changes_what_the_encoder_sees_not_the_geometry(frame):
    dark = (frame.rgb.astype(np.float32) * 0.25).astype(np.uint8)
    eq = clahe_rgb(dark)
    assert eq.shape == dark.shape and eq.dtype == np.uint8
    import cv2

    def lum(x):
        return cv2.cvtColor(x, cv2.COLOR_RGB2LAB)[..., 0].astype(np.float64)

    def spread(x):
        return np.subtract(*np.percentile(lum(x), [95, 5]))

    assert lum(eq).mean() > lum(dark).mean() and spread(eq) > spread(dark)
    from dataclasses import replace

    dim = replace(frame, rgb=dark)
    enc = MaskAndExtentEncoder(windows=False)
    seen = []
    enc.embed_crops = lambda crops, _f=enc.embed_crops: (seen.append([c.rgb.copy() for c in crops]), _f(crops))[1]
    Detector(enc, clahe=False).detect(dim, "cube")
    Detector(enc, clahe=True).detect(dim, "cube")
    assert len(seen[0]) == len(seen[1]) == len(SCENE)  # same proposals
    assert np.mean([c.mean() for c in seen[1]]) > np.mean([c.mean() for c in seen[0]])
    enc.windows = True
    SlidingWindowDetector(enc, mode="batched", clahe=True).detect(dim, "cube")


def test_relations_apply_to_windows(tiny_dir, frame):
    enc = ClipEncoder(str(tiny_dir), local_files_only=True)
    det = SlidingWindowDetector(enc, mode="batched", threshold=0.0)
    r = det.detect(frame, "the leftmost cube")
    assert r.parse.relations == ["leftmost"] and r.relation_notes
    assert r.best is not None
