"""Query validation and foundation parsing."""

from __future__ import annotations

import numpy as np
import pytest

from perception import MAX_QUERY_CHARS, QueryError, parse_query, validate_query


@pytest.mark.parametrize("text", ["", "   ", "\n\t  "])
def test_empty_query_is_rejected_clearly(text):
    with pytest.raises(QueryError, match="empty"):
        validate_query(text)
    with pytest.raises(ValueError):
        parse_query(text)


def test_overlong_query_names_the_limit():
    with pytest.raises(QueryError) as err:
        validate_query("x" * 10_000)
    assert str(MAX_QUERY_CHARS) in str(err.value) and "10000" in str(err.value)
    assert validate_query("y" * MAX_QUERY_CHARS) == "y" * MAX_QUERY_CHARS


def test_articles_and_whitespace_stripped():
    q = parse_query("  The   red MUG ")
    assert q.text == "The red MUG" and q.target_phrase == "red mug" and q.relations == []
    assert parse_query("a blue cube").target_phrase == "blue cube"
    assert parse_query("pick up the duck").target_phrase == "duck"


@pytest.mark.parametrize(
    "text, phrase, relations",
    [
        ("the leftmost red cube", "red cube", ["leftmost"]),
        ("the left cube", "cube", ["leftmost"]),
        ("the red cube on the right", "red cube", ["rightmost"]),
        ("the closest mug", "mug", ["nearest"]),
        ("nearest ball", "ball", ["nearest"]),
        ("the farthest block", "block", ["farthest"]),
        ("the biggest green one", "green object", ["largest"]),
        ("smallest", "object", ["smallest"]),
        ("the largest leftmost box", "box", ["largest", "leftmost"]),
        ("the cube left of the mug", "cube", ["left of: mug"]),
        ("the second mug from the left", "mug", ["2nd leftmost"]),
        ("the 3rd ball from the right", "ball", ["3rd rightmost"]),
        ("the second largest cube", "cube", ["2nd largest"]),
        ("the second cube", "cube", ["2nd leftmost"]),
        ("the first duck from the front", "duck", ["nearest"]),
        ("grab the red ball to the right of the blue mug", "red ball", ["right of: blue mug"]),
        ("the duck next to the largest mug", "duck", ["next to: largest mug"]),
        ("the mug beside the duck", "mug", ["next to: duck"]),
        ("the cube closest to the ball", "cube", ["next to: ball"]),
        ("the mug nearest to me", "mug", ["nearest"]),
        ("the ball behind the box", "ball", ["behind: box"]),
        ("the cube in front of the mug", "cube", ["in front of: mug"]),
        ("the cube in the tray", "cube", ["in: tray"]),
        ("the leftmost cube in the tray", "cube", ["leftmost", "in: tray"]),
    ],
)
def test_relations_are_moved_out_of_the_phrase(text, phrase, relations):
    q = parse_query(text)
    assert q.target_phrase == phrase
    assert q.relations == relations
    assert q.relations == [r.describe() for r in q.spatial]
    assert phrase in q.describe()


def test_parse_keeps_structured_relations_and_display_names():
    q = parse_query("the second mug from the left of the red duck")
    # "left of X" binds first: the ordinal without a direction then reads left to right
    assert q.target_phrase == "mug"
    kinds = [(r.kind, r.rank, r.reference) for r in q.spatial]
    assert ("left_of", 1, "red duck") in kinds
    q = parse_query("the second mug from the left")
    assert q.spatial[0].kind == "leftmost" and q.spatial[0].rank == 2
    assert q.describe() == "target: 'mug' | relations: 2nd leftmost"
    # a hand-built parse (the console merges results this way) still resolves its superlatives
    from core.detection import QueryParse

    assert [r.kind for r in QueryParse("x", "cube", ["leftmost"]).structured()] == ["leftmost"]


@pytest.mark.parametrize(
    "text, phrase, relations",
    [
        ("the topmost object", "object", ["topmost"]),
        ("the highest cube", "cube", ["topmost"]),
        ("the top one", "object", ["topmost"]),
        ("the red cube on top", "red cube", ["topmost"]),
        ("the lowest object", "object", ["bottommost"]),
        ("the one nearest the tray", "object", ["next to: tray"]),
        ("the object closest to the bin", "object", ["next to: bin"]),
        ("the mug nearest the camera", "mug", ["nearest"]),  # "the camera" is the viewer, not a reference
        ("the nearest mug", "mug", ["nearest"]),  # a superlative before its noun stays one
        ("the biggest thing", "thing", ["largest"]),
        ("the blue object", "blue object", []),
    ],
)
def test_height_words_and_region_references(text, phrase, relations):
    q = parse_query(text)
    assert (q.target_phrase, q.relations) == (phrase, relations)


def test_category_head_and_region_names():
    from core.vocabulary import category_head, region_named

    assert category_head("purple elephant") == "elephant"
    assert category_head("red coffee cup") == "coffee cup"
    assert category_head("small toy duck") == "duck"
    assert category_head("big blue thing") == category_head("object") == category_head("grey one") == ""
    assert region_named("the tray") == region_named("bin") == "tray"
    assert region_named("the red mug") is None and region_named(None) is None


_WORDS = ("mug", "cup", "coffee", "duck", "cube", "banana", "elephant", "table")


def _word_embed(texts):
    """A toy text embedding: one axis per word (phrases sharing a word are similar), one for the rest."""
    out = np.zeros((len(texts), len(_WORDS) + 1), np.float32)
    for i, t in enumerate(texts):
        for w in t.split():
            out[i, _WORDS.index(w) if w in _WORDS else -1] = 1.0
    return out


def test_vocabulary_check_refuses_heads_nearer_a_known_unknown():
    from perception.detector import VocabularyCheck

    check = VocabularyCheck(["mug", "duck", "cube"], ["mug", "cup", "coffee mug", "duck", "cube"],
                            ["banana", "elephant", "table"], ["table"], _word_embed)
    assert check.unknown("red mug") is None and check.unknown("coffee cup") is None
    assert check.unknown("blue object") is None and check.unknown("thing") is None  # no head: colour only
    msg = check.unknown("purple elephant")
    assert msg is not None and "'elephant'" in msg and "an 'elephant'" in msg
    assert "mug, duck and cube" in msg and "the blue object" in msg
    msg = check.unknown("banana")
    assert msg is not None and msg.startswith("I don't know what a 'banana' looks like")
    assert "not an object I can pick" in (check.unknown("table") or "")


@pytest.fixture(scope="module")
def embedded_detector():
    import os

    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from perception import Detector, make_encoder

    return Detector(make_encoder("embedded"))


def test_unknown_categories_with_the_embedded_model(embedded_detector):
    from core import vocabulary as vocab
    from perception.query import UnknownCategoryError
    from sim.synthetic import SyntheticObject as Obj
    from sim.synthetic import render_scene

    det = embedded_detector
    for known in ("coffee cup", "the red coffee cup", "mug", "the blue object", "the biggest thing",
                  "the topmost object", "the one nearest the tray", "dice", "the small toy duck"):
        assert det.unknown_category(known) is None, known
    frame, _ = render_scene([Obj.on_table("box", (0.0, 0.0), (0.05, 0.05, 0.05), (230, 220, 40))])
    for unknown, head in (("banana", "banana"), ("the purple elephant", "elephant")):
        with pytest.raises(UnknownCategoryError, match=f"'{head}'") as err:
            det.detect(frame, unknown)
        assert err.value.head == head and "mug, duck, teddy bear" in str(err.value)
        many = det.detect_many(frame, [unknown, "cube"])
        assert many[0].detections == [] and f"'{head}'" in many[0].relation_notes[0]
        assert len(many[1].proposals) == 1  # the other query is answered as usual
    # The margin as chosen (core.vocabulary.UNKNOWN_MARGIN): validation synonyms pass, validation
    # unknowns are refused; held-out synonyms all pass.
    check = det.vocabulary
    assert check is not None
    val_ok = [check.unknown(s) is None for syn in vocab.VALIDATION_SYNONYMS.values() for s in syn]
    assert sum(val_ok) >= 0.9 * len(val_ok)
    assert sum(check.unknown(s) is not None for s in vocab.VALIDATION_UNKNOWN_NOUNS) >= 16
    assert all(check.unknown(s) is None for syn in vocab.HELDOUT_SYNONYMS.values() for s in syn)
    assert sum(check.unknown(s) is not None for s in vocab.HELDOUT_UNKNOWN_NOUNS) >= 12
