"""The backend interface: the text-embedding cache, the registry's errors, capability protocols, and the
detector's per-call results and worker lifetime."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from perception import Detector, ModelLoadError, TextEmbeddingCache, make_encoder
from perception.models.base import (
    Autocasting,
    CachesTextEmbeddings,
    CalibratedScorer,
    ClassBankPosterior,
    CountsForwardPasses,
    DefaultThreshold,
    FloatArray,
    FrameLevelDetector,
    PreferredCropSize,
    ProposalCrop,
    ScaledSimilarity,
    VisionLanguageEncoder,
)
from perception.models.registry import DEFAULT_SPEC
from perception.proposals import RayCache, pixel_rays, valid_points
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene

SCENE = [
    Obj.on_table("box", (-0.1, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),
    Obj.on_table("cylinder", (0.1, 0.05), (0.05, 0.05, 0.08), (30, 40, 220)),
]


@pytest.fixture(scope="module")
def frame():
    return render_scene(SCENE, width=320, height=240)[0]


class Recorder:
    """A batch-embed callback that records what it was asked for."""

    def __init__(self, dim: int = 4, delay_s: float = 0.0) -> None:
        self.dim = dim
        self.delay_s = delay_s
        self.calls: list[list[str]] = []

    def __call__(self, texts: list[str]) -> np.ndarray:
        self.calls.append(list(texts))
        time.sleep(self.delay_s)
        return np.stack([np.full(self.dim, float(len(t)), np.float32) for t in texts])


# ------------------------------------------------------------------------------- TextEmbeddingCache


def test_text_cache_embeds_each_new_string_once():
    rec = Recorder()
    cache = TextEmbeddingCache(rec, dim=4)
    a = cache.embed(["red cube", "mug", "red cube"])
    assert rec.calls == [["red cube", "mug"]]  # one batch, duplicates once
    assert a.shape == (3, 4) and a.dtype == np.float32
    np.testing.assert_array_equal(a[0], a[2])
    b = cache.embed(["mug", "ball", "red cube"])
    assert rec.calls == [["red cube", "mug"], ["ball"]]  # only the new string
    np.testing.assert_array_equal(b[0], a[1])
    assert cache.batches == 2 and cache.hits == 2 and len(cache) == 3 and "ball" in cache
    cache.embed(["ball", "mug"])
    assert len(rec.calls) == 2 and cache.hits == 4  # nothing new: no call at all
    assert cache.embed([]).shape == (0, 4) and len(rec.calls) == 2


def test_text_cache_set_aside_pays_again_then_restores():
    rec = Recorder()
    cache = TextEmbeddingCache(rec, dim=4)
    cache.embed(["mug"])
    with cache.set_aside():
        assert "mug" not in cache
        cache.embed(["mug", "cube"])
    assert rec.calls == [["mug"], ["mug", "cube"]]
    assert "mug" in cache and "cube" not in cache  # what was embedded meanwhile is dropped


def test_text_cache_rejects_a_callback_of_the_wrong_shape():
    cache = TextEmbeddingCache(lambda texts: np.zeros((len(texts), 3), np.float32), dim=4)
    with pytest.raises(ValueError, match="dim 4"):
        cache.embed(["x"])


def test_text_cache_concurrent_callers_never_embed_a_string_twice():
    rec = Recorder(delay_s=0.05)
    cache = TextEmbeddingCache(rec, dim=4)
    words = ["red cube", "blue ball", "mug"]
    threads = [threading.Thread(target=cache.embed, args=(words,)) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    embedded = [w for call in rec.calls for w in call]
    assert sorted(embedded) == sorted(words)


# ------------------------------------------------------------------------------------------ registry


@pytest.mark.parametrize("spec", ["yolo", "clip:vit", "embeded", "owl-vit"])
def test_unknown_spec_is_a_model_load_error_that_lists_the_choices(spec):
    with pytest.raises(ModelLoadError) as err:
        make_encoder(spec)
    message = str(err.value)
    assert repr(spec) in message
    for choice in ("embedded", "attributes", "random:vit-b32", "owl:ID_OR_DIR", "owner/name"):
        assert choice in message, choice


def test_unknown_random_preset_names_the_presets():
    with pytest.raises(ModelLoadError, match=r"'nope'.*tiny.*vit-b32"):
        make_encoder("random:nope")


def test_missing_paths_are_named(tmp_path):
    with pytest.raises(ModelLoadError, match="nowhere"):
        make_encoder(f"embedded:{tmp_path / 'nowhere'}")
    with pytest.raises(ModelLoadError, match="no-such-checkpoint"):
        make_encoder(str(tmp_path / "no-such-checkpoint"))
    with pytest.raises(ModelLoadError, match="no-such-owl"):
        make_encoder(f"owl:{tmp_path / 'no-such-owl'}")


def test_default_spec_is_the_embedded_model():
    assert DEFAULT_SPEC == "embedded"
    assert make_encoder("default").name == "embedded"


# ------------------------------------------------------------------------------ capability protocols


class Plain:
    """The core protocol only."""

    name = "plain"

    def embed_texts(self, texts: list[str]) -> FloatArray:
        return np.stack([self._vec(t) for t in texts]) if texts else np.zeros((0, 3), np.float32)

    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray:
        return np.stack([self._vec(str(c.proposal.proposal_id)) for c in crops])

    @staticmethod
    def _vec(text: str) -> FloatArray:
        v = np.array([1.0, 0.1 * len(text), 0.5], np.float32)
        return (v / np.linalg.norm(v)).astype(np.float32)


class Calibrated(Plain):
    name = "calibrated"
    default_threshold = 0.25
    logit_scale = 7.0
    image_size = 48

    def __init__(self):
        self.image_forward_calls = 0
        self.crop_shapes: list[tuple[int, ...]] = []

    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray:
        self.image_forward_calls += 1
        self.crop_shapes += [c.rgb.shape for c in crops]
        return super().embed_crops(crops)

    def calibrated_scores(self, crop_emb, query):
        return np.full(len(crop_emb), 0.5)


def test_protocols_see_exactly_the_capabilities_an_encoder_has():
    plain, cal = Plain(), Calibrated()
    assert isinstance(plain, VisionLanguageEncoder) and isinstance(cal, VisionLanguageEncoder)
    for proto in (CalibratedScorer, DefaultThreshold, ScaledSimilarity, PreferredCropSize, CountsForwardPasses):
        assert not isinstance(plain, proto), proto
        assert isinstance(cal, proto), proto
    for proto in (ClassBankPosterior, FrameLevelDetector, Autocasting, CachesTextEmbeddings):
        assert not isinstance(cal, proto), proto
    assert not isinstance(object(), VisionLanguageEncoder)


def test_detector_reads_capabilities_through_the_protocols(frame):
    plain = Detector(Plain())
    assert plain.threshold == 0.5 and plain.logit_scale == 10.0 and not plain.calibrated
    assert plain.backend == "plain"
    enc = Calibrated()
    det = Detector(enc)
    assert det.threshold == 0.25 and det.logit_scale == 7.0 and det.calibrated
    r = det.detect(frame, "red cube")
    assert enc.crop_shapes and all(s == (48, 48, 3) for s in enc.crop_shapes)  # its preferred crop size
    assert all(d.score == 0.5 for d in r.all_scores)  # its calibrated score, not the softmax
    assert len(r.detections) == len(SCENE)
    r_plain = plain.detect(frame, "red cube")
    assert all(0.0 < d.score < 1.0 for d in r_plain.all_scores)  # background softmax


# ------------------------------------------------------------------------------- per-call results


def test_encoder_passes_come_back_per_call_not_on_the_detector(frame):
    enc = Calibrated()
    det = Detector(enc)
    first = det.detect(frame, "cube")
    many = det.detect_many(frame, ["cube", "ball", "the leftmost cube"])
    assert first.encoder_passes == 1
    assert [r.encoder_passes for r in many] == [1, 1, 1]  # one pass shared by the frame's queries
    assert enc.image_forward_calls == 2
    assert not hasattr(det, "_last_passes")
    assert Detector(Plain()).detect(frame, "cube").encoder_passes == 1  # no counter: one batch per frame


def test_detect_many_reuses_one_worker_and_close_shuts_it_down(frame):
    seen: list[threading.Thread] = []

    class Watching(Calibrated):
        def embed_texts(self, texts: list[str]) -> FloatArray:
            seen.append(threading.current_thread())
            return super().embed_texts(texts)

    with Detector(Watching()) as det:
        for _ in range(3):
            det.detect_many(frame, ["cube", "ball"])
        workers = {t for t in seen if t is not threading.current_thread()}
        assert len(workers) == 1  # one worker thread for every call
        (worker,) = workers
        assert worker.name.startswith("detector-text") and worker.is_alive()
    assert not worker.is_alive()  # shut down on leaving the block
    det.close()  # idempotent
    seen.clear()
    assert len(det.detect_many(frame, ["cube"])) == 1  # still works, text on the caller's thread
    assert set(seen) == {threading.current_thread()}


def test_a_failing_text_prefetch_is_raised_to_the_caller(frame):
    class Broken(Calibrated):
        def embed_texts(self, texts: list[str]) -> FloatArray:
            raise RuntimeError("text tower broke")

    with Detector(Broken()) as det, pytest.raises(RuntimeError, match="text tower broke"):
        det.detect_many(frame, ["cube"])


# ---------------------------------------------------------------------------------------- ray cache


def test_rays_are_the_back_projection_of_unit_depth_and_cached_per_camera(frame):
    from dataclasses import replace

    from core.pointcloud import depth_to_points

    cache = RayCache(max_cameras=2)
    idx, pts = valid_points(frame, cache)
    ref, valid = depth_to_points(frame)
    np.testing.assert_allclose(pts, ref.reshape(-1, 3)[idx], atol=1e-12)
    assert len(idx) == int(valid.sum())
    rays = cache.rays(frame)
    assert cache.rays(frame) is rays and len(cache) == 1  # computed once for this camera
    np.testing.assert_array_equal(rays, pixel_rays(frame))
    moved = frame.cam_to_world.copy()
    for dx in (0.1, 0.2):
        moved[0, 3] += dx
        cache.rays(replace(frame, cam_to_world=moved.copy()))
    assert len(cache) == 2  # bounded: the oldest camera dropped
    assert cache.rays(frame) is not rays
