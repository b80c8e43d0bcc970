"""Operator query checks and parsing into a target phrase plus spatial relations.

``validate_query`` rejects what no detector can answer (empty, whitespace-only, over
``MAX_QUERY_CHARS``). ``parse_query`` splits a query into the phrase the vision-language model must
recognise and the spatial words geometry resolves in 3D (:mod:`perception.spatial`): articles and a
leading command verb are dropped, and the words below become :class:`~core.detection.Relation`
values (``QueryParse.spatial``; their display names in ``QueryParse.relations``).

    kind          words
    leftmost      leftmost, left, "on/to/at the left (side)", "from the left"
    rightmost     rightmost, right, "on/to/at the right (side)", "from the right"
    nearest       nearest, closest, "near(est) to me / the camera", "from the front"
    farthest      farthest, furthest, "from the back"
    largest       largest, biggest
    smallest      smallest, tiniest
    topmost       topmost, highest, uppermost, top, "on top" (the highest top: "the topmost object" of a pile)
    bottommost    bottommost, lowest
    left_of X     "(to/on the) left of X"
    right_of X    "(to/on the) right of X"
    next_to X     "next to X", "beside X", "near X", "by X", "closest/nearest (to) the X"
    behind X      "behind X" (farther up the image than X, on the table: see perception.spatial)
    in_front_of X "in front of X"
    in tray       "in/inside the tray|bin|basket"

A reference X that names a region ("the one nearest the tray") is resolved against the region itself
(:mod:`perception.spatial`), not looked up as an object.

Ordinals (first .. fifth, 1st .. 5th) set the rank of the superlative they go with: "the second mug
from the left" -> leftmost rank 2, "the 2nd largest cube" -> largest rank 2; an ordinal with no
direction reads left to right ("the third cube" -> leftmost rank 3). The reference X of a binary
relation is the rest of the query; the detector parses and resolves it as a query of its own.
"""

from __future__ import annotations

import re

from core.detection import BinaryRelationKind, QueryParse, Relation
from core.vocabulary import REGION_ALIASES, SUPERLATIVE_WORDS, SuperlativeKind

MAX_QUERY_CHARS = 200

_ARTICLES = {"the", "a", "an"}
_COMMAND = re.compile(
    r"^(please\s+)?(pick\s+up|pick|grab|get|take|find|select|show(\s+me)?|give\s+me)\s+", re.IGNORECASE
)
_SIDE_PHRASE = re.compile(r"\b(on|to|at)\s+the\s+(left|right)(\s+side)?\b(?!\s+of\b)", re.IGNORECASE)
_TO_ME = re.compile(r"\b(nearest|closest)\s+to\s+(me|the\s+camera|the\s+robot)\b", re.IGNORECASE)


class QueryError(ValueError):
    """A query the detector cannot run; the message is meant for the operator."""


class UnknownCategoryError(QueryError):
    """The query names a kind of object the model does not know ("banana"); the message says so and
    lists what it knows. Raised by :meth:`perception.detector.Detector.detect` before any compute."""

    def __init__(self, message: str, head: str) -> None:
        super().__init__(message)
        self.head = head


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


_REGION = re.compile(
    r"\b(?:in|inside|within|into)\s+(?:the\s+|a\s+)?(" + "|".join(sorted(REGION_ALIASES)) + r")\b", re.IGNORECASE
)
_NEAREST_THE = re.compile(r"\b(nearest|closest)\s+(?=(?:the|a|an)\s)", re.IGNORECASE)
""""the one nearest the tray": "nearest" + an article reads as "nearest to" (a superlative followed by a
noun, "the nearest mug", stays a superlative)."""
_ON_TOP = re.compile(r"\bon\s+top\b(?!\s+of\b)", re.IGNORECASE)
_BINARY = re.compile(
    r"\b(?:(?:(?:on|to|at)\s+the\s+)?(?P<side>left|right)\s+of"
    r"|(?P<next>next\s+to|beside|near|by|(?:nearest|closest)\s+to)"
    r"|(?P<behind>behind)"
    r"|(?P<front>in\s+front\s+of))\s+(?P<ref>\S.*)$",
    re.IGNORECASE,
)
_ORDINAL = re.compile(r"\b(first|second|third|fourth|fifth|1st|2nd|3rd|4th|5th)\b", re.IGNORECASE)
_ORDINAL_RANK = {"first": 1, "second": 2, "third": 3, "fourth": 4, "fifth": 5,
                 "1st": 1, "2nd": 2, "3rd": 3, "4th": 4, "5th": 5}
_FROM_SIDE = re.compile(r"\bfrom\s+the\s+(left|right|front|back|camera|near\s+side|far\s+side)\b", re.IGNORECASE)
_FROM_KIND: dict[str, SuperlativeKind] = {"left": "leftmost", "right": "rightmost", "front": "nearest", "camera": "nearest",
                                          "near side": "nearest", "back": "farthest", "far side": "farthest"}


def parse_query(text: str) -> QueryParse:
    """Validate and split a query into target phrase + spatial relations (see the module doc)."""
    cleaned = validate_query(text)
    work = cleaned.lower()
    work = re.sub(r"[^\w\s'-]", " ", work)  # punctuation -> space (keeps "teddy-bear", "o'clock")
    work = " ".join(_COMMAND.sub("", work.strip()).split())
    superlatives: list[tuple[int, SuperlativeKind]] = []  # (position in the text, kind)
    others: list[Relation] = []

    def _add(pos: int, kind: SuperlativeKind) -> None:
        if kind not in [k for _, k in superlatives]:
            superlatives.append((pos, kind))

    def _region(m: re.Match[str]) -> str:
        region = REGION_ALIASES[m.group(1).lower()]
        if not any(r.kind == "in" for r in others):
            others.append(Relation("in", region=region))
        return " "

    def _me(mm: re.Match[str]) -> str:
        _add(mm.start(), "nearest")
        return " "

    def _top(mm: re.Match[str]) -> str:
        _add(mm.start(), "topmost")
        return " "

    work = _REGION.sub(_region, work)
    work = _NEAREST_THE.sub(lambda mm: f"{mm.group(1)} to ", work)
    work = _TO_ME.sub(_me, work)
    work = _ON_TOP.sub(_top, work)
    m = _BINARY.search(work)
    if m is not None:
        ref = " ".join(m.group("ref").split())
        ref = re.sub(r"^(the|a|an)\s+", "", ref) or "object"
        kind: BinaryRelationKind
        if m.group("side"):
            kind = "left_of" if m.group("side").lower() == "left" else "right_of"
        elif m.group("next"):
            kind = "next_to"
        elif m.group("behind"):
            kind = "behind"
        else:
            kind = "in_front_of"
        others.append(Relation(kind, reference=ref))
        work = work[: m.start()]

    rank = 1
    om = _ORDINAL.search(work)
    if om is not None:
        rank = _ORDINAL_RANK[om.group(1).lower()]
        work = work[: om.start()] + " " + work[om.end():]

    def _from(mm: re.Match[str]) -> str:
        _add(mm.start(), _FROM_KIND[" ".join(mm.group(1).lower().split())])
        return " "

    def _side(mm: re.Match[str]) -> str:
        _add(mm.start(), SUPERLATIVE_WORDS[mm.group(2).lower()])
        return " "

    work = _FROM_SIDE.sub(_from, work)
    work = _SIDE_PHRASE.sub(_side, work)
    words = work.split()
    kept: list[str] = []
    for i, word in enumerate(words):
        nxt = words[i + 1] if i + 1 < len(words) else ""
        if word in SUPERLATIVE_WORDS and nxt not in ("of", "to", "from"):
            _add(10_000 + i, SUPERLATIVE_WORDS[word])  # after the phrase-level ones found above
            continue
        kept.append(word)
    kept = [w for w in kept if w not in _ARTICLES]
    # Drop a trailing preposition left behind by a removed phrase ("the cube on" -> "the cube").
    while kept and kept[-1] in ("on", "to", "at", "in", "side", "from"):
        kept.pop()
    if kept == ["one"] or not kept:
        kept = ["object"]
    elif kept[-1] == "one":
        kept[-1] = "object"
    kinds: list[SuperlativeKind] = [k for _, k in superlatives]
    if om is not None and not kinds:
        kinds = ["leftmost"]  # "the second mug": read left to right
    spatial = [Relation(k, rank=rank if i == 0 else 1) for i, k in enumerate(kinds)] + others
    return QueryParse(
        text=cleaned,
        target_phrase=" ".join(kept),
        relations=[r.describe() for r in spatial],
        spatial=spatial,
    )
