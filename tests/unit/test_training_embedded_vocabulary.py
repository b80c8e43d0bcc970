"""Vocabulary and held-out splits of the embedded model: what training may and may not see."""

from __future__ import annotations

import numpy as np
import pytest

from core import vocabulary as vocab
from training.embedded.train import heldout_combo_mask, training_split


def _all_held_synonyms() -> list[str]:
    return [s for v in vocab.HELDOUT_SYNONYMS.values() for s in v]


def test_palette_and_categories_mirror_the_sim_catalog():
    from sim.catalog import CATALOG, CATEGORIES, COLORS, SIZE_CLASSES

    assert tuple(COLORS) == vocab.COLORS
    assert tuple(CATEGORIES) == vocab.CATEGORIES
    assert tuple(SIZE_CLASSES) == vocab.SIZES
    pairs = {(e.color, e.category) for e in CATALOG}
    for combo in vocab.UNTRAINED_COMBOS:
        assert combo in pairs, f"untrained combo {combo} is not in the catalog"
    assert not set(vocab.HELDOUT_COMBOS) & set(vocab.VALIDATION_COMBOS)
    # Every category keeps at least two trained colours, and the neutral colour is never untrained.
    for cat in vocab.CATEGORIES:
        trained = {k for k, c in pairs if c == cat} - {k for k, c in vocab.UNTRAINED_COMBOS if c == cat}
        assert len(trained) >= 2, cat
    assert "gray" not in {k for k, _ in vocab.UNTRAINED_COMBOS}


def test_named_heldout_lists():
    held = _all_held_synonyms()
    for must in ("dice", "carton", "wooden plank"):
        assert must in held
    assert len(held) >= 8
    assert set(vocab.HELDOUT_SYNONYMS) == set(vocab.CATEGORIES)  # about one per category
    assert 6 <= len(vocab.HELDOUT_COMBOS) <= 12
    # The three synonym tables are disjoint.
    train = {s for v in vocab.TRAIN_SYNONYMS.values() for s in v}
    val = {s for v in vocab.VALIDATION_SYNONYMS.values() for s in v}
    assert not (train & set(held)) and not (train & val) and not (val & set(held))


def test_training_texts_never_use_heldout_synonyms_or_combos():
    descs = vocab.training_descriptions()
    texts = [d.text for d in descs]
    assert len(texts) == len(set(texts))
    joined = "\n".join(texts)
    for s in _all_held_synonyms() + [s for v in vocab.VALIDATION_SYNONYMS.values() for s in v]:
        assert not any(vocab._word_in(s, t) for t in texts), s
    held = set(vocab.UNTRAINED_COMBOS)
    for d in descs:
        assert not (d.names_pairs() & held), d
    for k, c in vocab.HELDOUT_COMBOS:
        assert f"{k} {c}" not in texts
        assert f"\n{k} {c}\n" not in f"\n{joined}\n"
    # ...while the seen combos and every category are trained.
    assert "blue mug" in texts and "red cube" in texts and "mug" in texts


def test_check_training_texts_rejects_violations():
    vocab.check_training_texts(["red cube", "a blue mug", "rubber duck"])
    for bad in ("red dice", "a carton", "small wooden plank", "tea mug", "red mug", "a red cup", "green cube", "pink duck", "a pink rubber duck"):
        with pytest.raises(ValueError):
            vocab.check_training_texts(["red cube", bad])


def test_crop_split_drops_heldout_combo_crops():
    colors = np.array([vocab.COLORS.index(k) for k in ("red", "red", "green", "green", "blue", "red")])
    cats = np.array([vocab.CATEGORIES.index(c) for c in ("mug", "cube", "cube", "ball", "lego brick", "mug")])
    cats[-1] = -1  # a background crop
    colors[-1] = -1
    data = {"color": colors, "category": cats}
    held = heldout_combo_mask(colors, cats)
    assert held.tolist() == [True, False, True, False, True, False]
    assert ("green", "ball") in vocab.VALIDATION_COMBOS  # untrained too, but not held out
    assert training_split(data).tolist() == [1, 5]


def test_truth_matrix_predicates():
    descs = [
        vocab.Description("cube", categories=frozenset({"cube"})),
        vocab.Description("red cube", colors=frozenset({"red"}), categories=frozenset({"cube"})),
        vocab.Description("small red cube", colors=frozenset({"red"}), categories=frozenset({"cube"}), size="small"),
        vocab.Description("block", categories=frozenset({"cube", "jenga block"})),
        vocab.Description("red object", colors=frozenset({"red"})),
        vocab.Description("table", background=True),
        vocab.Description("banana", distractor=True),
    ]
    t = vocab.truth_matrix(
        descs, ["red", "blue", "red", None], ["cube", "cube", "jenga block", None], ["medium", "small", "medium", None]
    )
    assert t.tolist() == [
        [True, True, False, True, True, False, False],
        [True, False, False, True, False, False, False],
        [False, False, False, True, True, False, False],
        [False, False, False, False, False, True, False],
    ]
