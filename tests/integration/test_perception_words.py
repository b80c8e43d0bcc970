"""Words around a known name ground as the name; a query that matches nothing names what is closest."""

from __future__ import annotations

import os

import pytest

from core import vocabulary as vocab


def test_known_name_and_grounded_phrase_rules():
    assert vocab.known_name("pizza box") == ("box", frozenset({"box"}))
    assert vocab.known_name("cuppy") == ("cup", frozenset({"mug"}))
    assert vocab.known_name("legos") == ("lego", frozenset({"lego brick"}))
    assert vocab.known_name("coffee mug") == ("coffee mug", frozenset({"mug"}))  # the longest name
    for unknown in ("cup holder", "purple elephant", "giraffe wearing hat", "candy", "teapot"):
        assert vocab.known_name(unknown) is None, unknown
    assert vocab.grounded_phrase("shiny red toothbrush cup") == "red cup"
    assert vocab.grounded_phrase("small red bricky thing") == "small red brick"
    assert vocab.grounded_phrase("red coffee mug") is None  # a name as it stands
    assert vocab.grounded_phrase("red cylindery block") is None  # a modifier names another category
    assert vocab.grounded_phrase("the red one") is None
    unknowns = (*vocab.VALIDATION_UNKNOWN_NOUNS, *vocab.HELDOUT_UNKNOWN_NOUNS, *vocab.DISTRACTOR_NOUNS)
    assert [n for n in unknowns if vocab.known_name(vocab.category_head(n)) is not None] == []


@pytest.fixture(scope="module")
def embedded():
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from perception import Detector, make_encoder

    return Detector(make_encoder("embedded"))


def test_extra_words_around_a_name_are_not_refused(embedded):
    for query in ("the red toothbrush cup", "the purple tennis ball", "the white pizza box", "my little cuppy"):
        assert embedded.unknown_category(query) is None, query
    for query in ("the purple elephant", "a purple giraffe wearing a hat", "the yellow banana"):
        assert embedded.unknown_category(query) is not None, query


def test_a_no_match_answer_names_the_closest_objects(embedded):
    from perception.depth_scale import correct_depth_scale
    from pipeline import PickPipeline
    from sim import CATALOG, SceneSpec, SimWorld

    world = SimWorld(SceneSpec(seed=1000, num_objects=6))
    try:
        frame, _ = correct_depth_scale(world.render(), world.table_height)
        truth = {f"{o.entry.color} {o.entry.category}" for o in world.objects}
        categories = [o.entry.category for o in world.objects]
        target = next(o for o in world.objects if categories.count(o.entry.category) == 1)
        colour = next(e.color for e in CATALOG if e.category == target.entry.category and e.color != target.entry.color)
        result = PickPipeline(world, embedded).detect(frame, f"the {colour} {target.entry.category}")
        assert result.detections == []
        names = [n for n, _ in result.closest]
        assert names and names[0] == f"{target.entry.color} {target.entry.category}"  # the same kind first
        assert set(names) <= truth, (names, truth)  # named as the sim's ground truth names them
        scores = [round(s, 2) for _, s in result.closest]
        assert scores == sorted(scores, reverse=True)
        assert result.closest_text().startswith(f"{names[0]} {result.closest[0][1]:.2f}")
    finally:
        world.close()
