"""The embedded model's training loop really learns (tiny synthetic data, seconds, no sim, no MiniLM)."""

from __future__ import annotations

import numpy as np
import torch

from core import vocabulary as vocab
from training.embedded.train import (
    TrainConfig,
    multi_positive_loss,
    recolour,
    recolour_table,
    rendered_palette,
    train_model,
)

PAIRS = [("red", "cube"), ("blue", "cube"), ("red", "ball"), ("blue", "ball"), ("green", "box")]
RGB = {"red": (215, 25, 25), "blue": (25, 60, 215), "green": (25, 165, 40)}


def _synthetic_crops(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:64, :64]
    rgb = np.zeros((n, 64, 64, 3), np.uint8)
    mask = np.zeros((n, 64, 64), bool)
    color = np.zeros(n, np.int8)
    category = np.zeros(n, np.int8)
    for i in range(n):
        k, c = PAIRS[i % len(PAIRS)]
        cx, cy, r = rng.uniform(26, 38), rng.uniform(26, 38), rng.uniform(14, 20)
        m = (np.hypot(xx - cx, yy - cy) < r) if c == "ball" else ((abs(xx - cx) < r) & (abs(yy - cy) < r * (0.6 if c == "box" else 1.0)))
        shade = rng.uniform(0.8, 1.0)
        rgb[i] = (40, 35, 30)
        rgb[i][m] = (np.asarray(RGB[k]) * shade).astype(np.uint8)
        mask[i] = m
        color[i], category[i] = vocab.COLORS.index(k), vocab.CATEGORIES.index(c)
    return {
        "rgb": rgb,
        "mask": mask,
        "extents": np.full((n, 3), 0.05, np.float32),
        "color": color,
        "category": category,
        "size": np.ones(n, np.int8),
    }


def test_multi_positive_loss_prefers_positives():
    logits = torch.tensor([[5.0, 0.0, 0.0], [0.0, 0.0, 5.0]])
    good = torch.tensor([[True, False, False], [False, False, True]])
    bad = torch.tensor([[False, True, False], [True, False, False]])
    assert multi_positive_loss(logits, good) < 0.05 < multi_positive_loss(logits, bad)
    none = torch.zeros_like(good)
    assert float(multi_positive_loss(logits, none)) == 0.0


def test_small_training_run_reduces_loss():
    torch.set_num_threads(2)
    data = _synthetic_crops(160)
    descs = [vocab.Description(f"{k} {c}", colors=frozenset({k}), categories=frozenset({c})) for k, c in PAIRS]
    descs += [vocab.Description(c, categories=frozenset({c})) for c in ("cube", "ball", "box")]
    descs += [vocab.Description(f"{k} object", colors=frozenset({k})) for k in RGB]
    descs += [vocab.Description("banana", distractor=True)]
    text_raw = np.random.default_rng(1).normal(size=(len(descs), 384)).astype(np.float32)
    text_raw /= np.linalg.norm(text_raw, axis=1, keepdims=True)
    cfg = TrainConfig(epochs=8, batch=32, lr=3e-3, texts_per_step=8, widths=(8, 16, 32, 32), seed=0)
    model = train_model(data, np.arange(len(data["rgb"])), descs, text_raw, np.arange(len(PAIRS)), cfg, progress=False)
    losses = [r["loss"] for r in cfg.log]
    assert len(losses) == 8
    assert losses[-1] < 0.6 * losses[0], losses
    assert cfg.log[-1]["acc"] > 0.45, cfg.log[-1]  # chance: 0.2
    assert not model.training


def test_recolour_repaints_the_mask_keeps_shading_and_never_makes_a_heldout_combo():
    data = _synthetic_crops(200, seed=3)
    # Make "purple" measurable, then hold out the (purple, ball) pair as the vocabulary does.
    purple = vocab.COLORS.index("purple")
    data["color"][:10] = purple
    data["rgb"][:10][data["mask"][:10]] = (120, 40, 160)
    assert ("purple", "ball") in vocab.HELDOUT_COMBOS
    palette = rendered_palette(data, np.arange(200))
    assert np.allclose(palette[vocab.COLORS.index("red")].numpy(), np.array(RGB["red"]) / 255 * 0.9, atol=0.06)
    assert torch.isnan(palette[vocab.COLORS.index("orange")]).all()  # never rendered: never a target
    allowed = recolour_table(palette)
    assert not allowed[vocab.CATEGORIES.index("ball"), purple]
    assert allowed[vocab.CATEGORIES.index("cube"), purple]

    rgb, mask = torch.from_numpy(data["rgb"]), torch.from_numpy(data["mask"])
    color = torch.from_numpy(data["color"].astype(np.int64))
    category = torch.from_numpy(data["category"].astype(np.int64))
    gen = torch.Generator().manual_seed(0)
    new_rgb, new_color = recolour(rgb, mask, color, category, palette, allowed, 1.0, gen)

    changed = new_color != color
    assert changed.float().mean() > 0.9  # every crop with another allowed colour got one
    assert torch.equal(new_rgb[~mask], rgb[~mask])  # outside the object nothing moves
    for i in torch.nonzero(changed).squeeze(1)[:40].tolist():
        assert allowed[category[i], new_color[i]]
        inside = new_rgb[i][mask[i]].float() / 255
        ref = palette[new_color[i]]
        # Painted in the new colour's reference, scaled by the crop's own shading.
        shade = (inside @ ref) / (ref @ ref)
        assert torch.allclose(inside, shade[:, None] * ref[None, :], atol=0.02)
    balls = category == vocab.CATEGORIES.index("ball")
    assert not bool((new_color[balls] == purple).any())


def test_model_card_marks_each_target_met_or_missed():
    from training.embedded.train import _target_lines

    det = {
        "grounding_top1_benchmark": 0.96,
        "latency_ms_median": 120.0,
        "by_kind": {
            "heldout-combo": {"grounding_top1": 0.80},
            "heldout-synonym": {"grounding_top1": 0.90},
            "absent": {"false_positive_rate": 0.0},
            "absent-synonym": {"false_positive_rate": 0.10},
        },
    }
    lines = {line.split(" | ")[0].lstrip("| "): line for line in _target_lines(det, 7.2, {"train_seconds": 400})[2:]}
    assert lines["grounding top-1, benchmark queries"].endswith("| met |")
    assert "**missed**" in lines["grounding top-1, held-out colour x category combos"]
    assert lines["grounding top-1, held-out synonyms"].endswith("| met |")
    assert "**missed**" in lines["false-positive rate, absent objects named by held-out synonyms"]
    assert "**missed**" in lines["median latency per frame"]
    assert lines["training"].endswith("| met |") and lines["weights"].endswith("| met |")
