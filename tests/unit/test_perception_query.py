"""Query validation and foundation parsing."""

from __future__ import annotations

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
