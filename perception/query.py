"""Operator query checks and foundation-level parsing.

``validate_query`` rejects what no detector can answer (empty, whitespace-only, over
``MAX_QUERY_CHARS``). ``parse_query`` splits a query into the phrase the vision-language model must
recognise and the spatial words geometry resolves: articles and a leading command verb are dropped,
and the superlatives below are recognised as modifiers and moved to ``QueryParse.relations`` under a
canonical name.

    canonical     words
    leftmost      leftmost, left, "on/to/at the left (side)"
    rightmost     rightmost, right, "on/to/at the right (side)"
    nearest       nearest, closest, "near(est) to me"
    farthest      farthest, furthest
    largest       largest, biggest
    smallest      smallest, tiniest

"left of the X" / "right of the X" (a relation between two objects) is left in the phrase for a later
parser to handle.
"""

from __future__ import annotations

import re

from .types import QueryParse

MAX_QUERY_CHARS = 200

RELATION_WORDS: dict[str, str] = {
    "leftmost": "leftmost",
    "left": "leftmost",
    "rightmost": "rightmost",
    "right": "rightmost",
    "nearest": "nearest",
    "closest": "nearest",
    "farthest": "farthest",
    "furthest": "farthest",
    "largest": "largest",
    "biggest": "largest",
    "smallest": "smallest",
    "tiniest": "smallest",
}
RELATIONS: tuple[str, ...] = ("leftmost", "rightmost", "nearest", "farthest", "largest", "smallest")

_ARTICLES = {"the", "a", "an"}
_COMMAND = re.compile(
    r"^(please\s+)?(pick\s+up|pick|grab|get|take|find|select|show(\s+me)?|give\s+me)\s+", re.IGNORECASE
)
_SIDE_PHRASE = re.compile(r"\b(on|to|at)\s+the\s+(left|right)(\s+side)?\b(?!\s+of\b)", re.IGNORECASE)
_TO_ME = re.compile(r"\b(nearest|closest)\s+to\s+(me|the\s+camera|the\s+robot)\b", re.IGNORECASE)


class QueryError(ValueError):
    """A query the detector cannot run; the message is meant for the operator."""


def validate_query(text: str) -> str:
    """Return the query with whitespace collapsed, or raise :class:`QueryError` saying why not."""
    if not isinstance(text, str):
        raise QueryError(f"Query must be text, got {type(text).__name__}.")
    cleaned = " ".join(text.split())
    if not cleaned:
        raise QueryError("Query is empty: type what to pick, e.g. 'the red mug'.")
    if len(cleaned) > MAX_QUERY_CHARS:
        raise QueryError(
            f"Query is too long ({len(cleaned)} characters); the limit is {MAX_QUERY_CHARS} characters."
        )
    return cleaned


def parse_query(text: str) -> QueryParse:
    """Validate and split a query into target phrase + foundation spatial relations."""
    cleaned = validate_query(text)
    work = cleaned.lower()
    work = re.sub(r"[^\w\s'-]", " ", work)  # punctuation -> space (keeps "teddy-bear", "o'clock")
    work = _COMMAND.sub("", work.strip())
    relations: list[str] = []

    def _add(rel: str) -> None:
        if rel not in relations:
            relations.append(rel)

    def _side(m: re.Match[str]) -> str:
        _add(RELATION_WORDS[m.group(2).lower()])
        return " "

    def _me(m: re.Match[str]) -> str:
        _add("nearest")
        return " "

    work = _TO_ME.sub(_me, work)
    work = _SIDE_PHRASE.sub(_side, work)
    words = work.split()
    kept: list[str] = []
    for i, word in enumerate(words):
        nxt = words[i + 1] if i + 1 < len(words) else ""
        if word in RELATION_WORDS and nxt not in ("of", "to", "from"):
            _add(RELATION_WORDS[word])
            continue
        kept.append(word)
    kept = [w for w in kept if w not in _ARTICLES]
    # Drop a trailing preposition left behind by a removed phrase ("the cube on" -> "the cube").
    while kept and kept[-1] in ("on", "to", "at", "in", "side"):
        kept.pop()
    if kept == ["one"] or not kept:
        kept = ["object"]
    elif kept[-1] == "one":
        kept[-1] = "object"
    return QueryParse(text=cleaned, target_phrase=" ".join(kept), relations=relations)
