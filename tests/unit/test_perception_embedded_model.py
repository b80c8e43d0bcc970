"""The shipped embedded model: offline loading, batched embedding, clear load errors, detector hooks."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from perception import Detector, ModelLoadError, make_crops, make_encoder, propose_objects
from perception.models.embedded import DEFAULT_WEIGHTS, EmbeddedEncoder, to_input
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene

REPO = Path(__file__).resolve().parents[2]

SCENE = [
    Obj.on_table("box", (-0.15, 0.0), (0.05, 0.05, 0.05), (220, 30, 30), yaw=0.3),
    Obj.on_table("box", (0.0, 0.06), (0.05, 0.05, 0.05), (30, 40, 210)),
    Obj.on_table("cylinder", (0.15, 0.0), (0.05, 0.05, 0.10), (30, 180, 40)),
    Obj.on_table("sphere", (0.05, -0.12), (0.05, 0.05, 0.05), (230, 220, 40)),
]


@pytest.fixture(scope="module")
def encoder() -> EmbeddedEncoder:
    return EmbeddedEncoder()


@pytest.fixture(scope="module")
def frame():
    return render_scene(SCENE)[0]


def test_shipped_weights_are_small_and_described():
    assert DEFAULT_WEIGHTS.is_file()
    assert DEFAULT_WEIGHTS.stat().st_size < 10e6
    cfg = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    assert 0.0 < cfg["calibration"]["threshold"] < 1.0
    assert cfg["splits"]["heldout_combos"] and cfg["splits"]["heldout_synonyms"]
    assert (DEFAULT_WEIGHTS.parent / "MODEL_CARD.md").is_file()


def test_embed_crops_in_one_forward(encoder, frame):
    proposals = propose_objects(frame).proposals
    assert len(proposals) == len(SCENE)
    crops = make_crops(frame, proposals, size=encoder.image_size)
    before = encoder.image_forward_calls
    emb = encoder.embed_crops(crops)
    assert encoder.image_forward_calls == before + 1
    assert emb.shape == (len(SCENE), 384) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    # Padding the batch does not change a row: one crop alone embeds the same as in the batch.
    np.testing.assert_allclose(encoder.embed_crops(crops[:1])[0], emb[0], atol=1e-5)
    # Crops of another size are resized like make_crops(size=64) does.
    big = make_crops(frame, proposals, size=96)
    assert encoder.embed_crops(big).shape == (len(SCENE), 384)
    assert encoder.embed_crops([]).shape == (0, 384)


def test_embed_texts_shapes_and_cache(encoder):
    t = encoder.embed_texts(["red cube", "blue ball", "red cube"])
    assert t.shape == (3, 384) and t.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, atol=1e-5)
    np.testing.assert_array_equal(t[0], t[2])
    assert encoder.embed_texts([]).shape == (0, 384)
    assert encoder.name == "embedded" and encoder.logit_scale > 1.0


def test_embedded_encoder_has_the_capabilities_the_detector_uses(encoder: EmbeddedEncoder):
    from perception.models.base import (
        CachesTextEmbeddings,
        CalibratedScorer,
        ClassBankPosterior,
        CountsForwardPasses,
        DefaultThreshold,
        FrameLevelDetector,
        PreferredCropSize,
        ScaledSimilarity,
    )

    protocols = (CalibratedScorer, DefaultThreshold, ClassBankPosterior, CountsForwardPasses, PreferredCropSize,
                 ScaledSimilarity, CachesTextEmbeddings)
    assert [p for p in protocols if not isinstance(encoder, p)] == []
    assert not isinstance(encoder, FrameLevelDetector)
    assert Detector(encoder).calibrated


def test_posterior_caches_are_bounded(encoder, frame):
    from perception.models.embedded.encoder import NEUTRAL_POSTERIOR_ENTRIES, POSTERIOR_ENTRIES

    crops = make_crops(frame, propose_objects(frame).proposals, size=encoder.image_size)
    emb = encoder.embed_crops(crops)
    for k in range(POSTERIOR_ENTRIES + 3):
        encoder.class_posterior(emb + np.float32(k) * 1e-3)
    assert len(encoder._posterior_cache) == POSTERIOR_ENTRIES
    assert 0 < len(encoder._neutral_posterior) <= NEUTRAL_POSTERIOR_ENTRIES


def test_make_encoder_registers_embedded():
    enc = make_encoder("embedded")
    assert isinstance(enc, EmbeddedEncoder)
    enc2 = make_encoder(f"embedded:{DEFAULT_WEIGHTS.parent}")
    assert isinstance(enc2, EmbeddedEncoder)


def test_missing_weights_raise_model_load_error_naming_the_path(tmp_path):
    missing = tmp_path / "nowhere" / "embedded.safetensors"
    with pytest.raises(ModelLoadError, match="nowhere"):
        EmbeddedEncoder(missing)
    with pytest.raises(ModelLoadError, match="nowhere"):
        make_encoder(f"embedded:{missing}")


def test_corrupt_weights_raise_model_load_error_naming_the_path(tmp_path):
    bad = tmp_path / "broken" / "embedded.safetensors"
    bad.parent.mkdir()
    shutil.copy(DEFAULT_WEIGHTS.with_suffix(".json"), bad.with_suffix(".json"))
    bad.write_bytes(b"\x00not a safetensors file at all" * 10)
    with pytest.raises(ModelLoadError, match="broken") as err:
        EmbeddedEncoder(bad)
    assert "corrupt" in str(err.value)
    # Truncated real file.
    bad.write_bytes(DEFAULT_WEIGHTS.read_bytes()[:5000])
    with pytest.raises(ModelLoadError, match="broken"):
        EmbeddedEncoder(bad)
    # Weights without their config.
    lone = tmp_path / "lone" / "embedded.safetensors"
    lone.parent.mkdir()
    shutil.copy(DEFAULT_WEIGHTS, lone)
    with pytest.raises(ModelLoadError, match=r"embedded\.json"):
        EmbeddedEncoder(lone)
    # A corrupt config.
    lone.with_suffix(".json").write_text("{not json")
    with pytest.raises(ModelLoadError, match="lone"):
        EmbeddedEncoder(lone)
    # A calibration mode this version does not know.
    config = json.loads(DEFAULT_WEIGHTS.with_suffix(".json").read_text())
    config["calibration"]["mode"] = "telepathic"
    lone.with_suffix(".json").write_text(json.dumps(config))
    with pytest.raises(ModelLoadError, match=r"lone.*'telepathic' is not one of \['joint', 'factorised'\]"):
        EmbeddedEncoder(lone)


def test_detector_takes_threshold_from_encoder_unless_given(encoder, frame):
    assert Detector(encoder).threshold == pytest.approx(encoder.default_threshold)
    assert Detector(encoder, threshold=0.9).threshold == 0.9
    assert Detector(encoder, threshold=0.0).threshold == 0.0
    result = Detector(encoder).detect(frame, "the red cube")
    assert result.threshold == pytest.approx(encoder.default_threshold)
    assert len(result.all_scores) == len(SCENE)
    assert all(0.0 <= d.score <= 1.0 for d in result.all_scores)
    assert all(d.score >= result.threshold for d in result.detections)


def test_loads_offline_without_network_and_keeps_perception_pybullet_free():
    code = (
        "import socket\n"
        "def _no(*a, **k):\n    raise OSError('network disabled in this test')\n"
        "socket.socket.connect = _no\nsocket.create_connection = _no\n"
        "import sys, perception\n"
        "assert 'pybullet' not in sys.modules and 'torch' not in sys.modules\n"
        "import perception.models.embedded, core.vocabulary, training.embedded.train\n"
        "assert 'pybullet' not in sys.modules, 'perception imported pybullet'\n"
        "e = perception.make_encoder('embedded')\n"
        "print(e.embed_texts(['red mug']).shape)\n"
        "assert 'pybullet' not in sys.modules\n"
    )
    env = dict(os.environ, HF_HUB_OFFLINE="1", TRANSFORMERS_OFFLINE="1")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "(1, 384)" in out.stdout


def test_numpy_input_path_gives_the_tensor_paths_bits_in_channels_last() -> None:
    rng = np.random.default_rng(5)
    rgb = rng.integers(0, 256, (3, 20, 24, 3), dtype=np.uint8)
    rgb[0, 0, :4] = [[0, 0, 0], [255, 255, 255], [1, 128, 254], [7, 8, 9]]  # the extremes included
    mask = rng.random((3, 20, 24)) > 0.5
    fast = to_input(rgb, mask)
    reference = to_input(torch.from_numpy(rgb), torch.from_numpy(mask))
    assert fast.shape == (3, 4, 20, 24) and fast.dtype == torch.float32
    assert torch.equal(fast, reference)
    assert fast.is_contiguous(memory_format=torch.channels_last)
    assert set(torch.unique(fast[:, 3]).tolist()) == {-1.0, 1.0}


def test_a_best_match_cut_by_the_image_edge_is_said_to_be(encoder):
    from core.detection import touches_image_edge

    cube_at = {"in view": 0.30, "cut": 0.46}  # the blue cube's x: the second runs off the image's right edge
    texts = {}
    for where, x in cube_at.items():
        frame, masks = render_scene([Obj.on_table("box", (0.0, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),
                                     Obj.on_table("box", (x, 0.05), (0.06, 0.06, 0.06), (30, 40, 210))])
        assert touches_image_edge(masks[1]) == (where == "cut")
        result = Detector(encoder).detect(frame, "the blue cube")
        assert result.best is not None
        texts[where] = result.edge_text()
    assert texts["in view"] == ""
    assert "cut by the image's edge" in texts["cut"]
