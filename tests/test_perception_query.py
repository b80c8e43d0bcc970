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
        ("the cube left of the mug", "cube left of mug", []),
    ],
)
def test_relations_are_moved_out_of_the_phrase(text, phrase, relations):
    q = parse_query(text)
    assert q.target_phrase == phrase
    assert q.relations == relations
    assert phrase in q.describe()
