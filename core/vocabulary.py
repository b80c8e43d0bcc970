"""Words: the palette and catalog names, spatial superlatives, and the embedded model's descriptions.

The colour names (:data:`COLORS`) and the superlative relation words (:data:`SUPERLATIVES`,
:data:`SUPERLATIVE_WORDS`) are defined here once; perception's query parser, spatial resolver, colour
naming and the embedded model all read them from this module.

A :class:`Description` is a phrase plus the predicate it asserts over an object's ground truth
(colour set, category set, size, or "background"). Training pulls each crop towards every description
that is true of it (multi-positive contrastive loss), so the predicate, not the string, is the label.

Three disjoint phrasings per category:

- ``TRAIN_SYNONYMS``: used in training texts.
- ``VALIDATION_SYNONYMS``: never trained on; used only to choose the calibration and the default
  threshold (a stand-in for "a wording the model has not seen").
- ``HELDOUT_SYNONYMS``: never trained on and never used for any choice; evaluation only.

``HELDOUT_COMBOS`` (evaluation) and ``VALIDATION_COMBOS`` (calibration): colour x category pairs (each in the sim catalog) whose crops are dropped from
training and whose colour+category phrasings never appear in a training text.

This module only holds words and small predicates: no torch, no sim, no pybullet. The colour and
category lists mirror ``sim.catalog`` (``tests/unit/test_training_embedded_vocabulary.py`` checks they agree).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Literal, TypeGuard, get_args

import numpy as np
import numpy.typing as npt

COLORS: tuple[str, ...] = (
    "red",
    "green",
    "blue",
    "yellow",
    "orange",
    "purple",
    "white",
    "black",
    "brown",
    "gray",
    "pink",
)
"""The sim palette's colour names, in ``sim.catalog.COLORS`` order."""

CATEGORIES: tuple[str, ...] = (
    "mug",
    "duck",
    "teddy bear",
    "cube",
    "lego brick",
    "jenga block",
    "domino",
    "ball",
    "cylinder",
    "box",
)
"""The sim catalog's categories, in ``sim.catalog.CATEGORIES`` order."""

SIZES: tuple[str, ...] = ("small", "medium", "large")

SuperlativeKind = Literal["leftmost", "rightmost", "nearest", "farthest", "largest", "smallest", "topmost", "bottommost"]
"""A relation that ranks the candidates by one geometric quantity ("the leftmost cube", "the topmost
object" of a pile: the highest top)."""
SUPERLATIVES: tuple[SuperlativeKind, ...] = get_args(SuperlativeKind)

SUPERLATIVE_WORDS: dict[str, SuperlativeKind] = {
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
    "topmost": "topmost",
    "highest": "topmost",
    "uppermost": "topmost",
    "top": "topmost",
    "bottommost": "bottommost",
    "lowest": "bottommost",
}
"""Query words that name a superlative, and the superlative each names."""


def is_superlative(kind: str) -> TypeGuard[SuperlativeKind]:
    """Whether ``kind`` is one of :data:`SUPERLATIVES`."""
    return kind in SUPERLATIVES

REGION_ALIASES: dict[str, str] = {"tray": "tray", "bin": "tray", "basket": "tray"}
"""Words that name a work cell region (``WorkCell.named_regions``), and the region each names: "in the
tray", "the object nearest the bin"."""


def region_named(phrase: str | None) -> str | None:
    """The region a reference phrase names ("the tray", "bin" -> "tray"), or None."""
    words = [w for w in re.findall(r"[\w-]+", (phrase or "").lower()) if w not in ("the", "a", "an")]
    return REGION_ALIASES.get(words[0]) if len(words) == 1 else None


COLOR_SYNONYMS: dict[str, tuple[str, ...]] = {"gray": ("grey",), "purple": ("violet",)}
"""Extra colour words (trained)."""

TRAIN_SYNONYMS: dict[str, tuple[str, ...]] = {
    "mug": ("cup", "coffee mug", "teacup", "drinking mug"),
    "duck": ("rubber duck", "duckie", "rubber ducky", "bath duck"),
    "teddy bear": ("teddy", "plush bear", "toy bear", "teddy toy", "stuffed animal"),
    "cube": ("block", "cube block", "square block", "toy cube"),
    "lego brick": ("lego", "lego block", "toy brick", "brick", "lego piece"),
    "jenga block": ("jenga piece", "wooden block", "jenga", "jenga brick", "block"),
    "domino": ("domino block", "domino game piece", "dominoes"),
    "ball": ("round ball", "bouncy ball", "orb", "rubber ball"),
    "cylinder": ("can", "tube", "tin can", "cylindrical block"),
    "box": ("package", "crate", "cardboard box", "container", "parcel"),
}
"""Category synonyms used in training. A phrase listed under several categories ("block") is true of
all of them."""

VALIDATION_SYNONYMS: dict[str, tuple[str, ...]] = {
    "mug": ("tea mug", "beer mug", "ceramic cup"),
    "duck": ("duckling", "squeaky duck", "plastic duck"),
    "teddy bear": ("plush toy", "cuddly bear", "soft toy"),
    "cube": ("cubic block", "six-sided block", "square piece"),
    "lego brick": ("plastic brick", "duplo brick", "interlocking brick"),
    "jenga block": ("wooden bar", "timber block", "wooden stick"),
    "domino": ("domino piece", "domino stone", "domino chip"),
    "ball": ("toy ball", "marble", "globe"),
    "cylinder": ("soda can", "drum", "pillar"),
    "box": ("shipping box", "gift box", "case"),
}
"""Never trained on; used to fit the calibration and default threshold. Three per category, some far
from every trained word ("globe", "pillar", "case"), so that the threshold is fitted on wordings as
unfamiliar as the held-out ones rather than on easy ones."""

HELDOUT_SYNONYMS: dict[str, tuple[str, ...]] = {
    "mug": ("coffee cup",),
    "duck": ("toy duck",),
    "teddy bear": ("stuffed bear",),
    "cube": ("dice",),
    "lego brick": ("building brick",),
    "jenga block": ("wooden plank",),
    "domino": ("domino tile",),
    "ball": ("sphere",),
    "cylinder": ("canister",),
    "box": ("carton",),
}
"""Evaluation only: never in a training text, never used to choose anything."""

HELDOUT_COMBOS: tuple[tuple[str, str], ...] = (
    ("red", "mug"),
    ("yellow", "duck"),
    ("pink", "teddy bear"),
    ("green", "cube"),
    ("blue", "lego brick"),
    ("yellow", "jenga block"),
    ("purple", "ball"),
    ("orange", "cylinder"),
    ("white", "box"),
)
"""(colour, category) pairs, each in the sim catalog: their crops are never trained on and no training
text names the pair."""

VALIDATION_COMBOS: tuple[tuple[str, str], ...] = (
    ("green", "mug"),
    ("pink", "duck"),
    ("white", "teddy bear"),
    ("orange", "cube"),
    ("red", "lego brick"),
    ("green", "jenga block"),
    ("blue", "domino"),
    ("green", "ball"),
    ("yellow", "cylinder"),
    ("blue", "box"),
)
"""Pairs kept out of training exactly like ``HELDOUT_COMBOS``, but used to choose the calibration (as
validation synonyms are): so the choice can see how unseen pairs fare without looking at the held-out
ones."""

UNTRAINED_COMBOS: tuple[tuple[str, str], ...] = HELDOUT_COMBOS + VALIDATION_COMBOS
"""Every pair training never sees (crops dropped, no text names it, never a recolouring target)."""

BACKGROUND_PROMPTS: tuple[str, ...] = (
    "table",
    "background",
    "an empty table surface",
    "robot arm",
    "a tray",
)
"""The detector's default background prompts (``perception.detector.DEFAULT_BACKGROUND_PROMPTS`` is this
tuple) and the calibration bank's background classes."""

TRAIN_BACKGROUND_PHRASES: tuple[str, ...] = (
    *BACKGROUND_PROMPTS,
    "the table",
    "wooden table",
    "table surface",
    "robot",
    "the robot",
    "robot gripper",
    "tray",
    "blue tray",
    "metal tray",
    "nothing",
)
"""Phrases true of proposals that are no catalog object (robot links, the tray, table edges)."""

DISTRACTOR_NOUNS: tuple[str, ...] = (
    "banana",
    "apple",
    "phone",
    "scissors",
    "laptop",
    "book",
    "pen",
    "pencil",
    "spoon",
    "fork",
    "knife",
    "shoe",
    "hat",
    "keyboard",
    "computer mouse",
    "glasses",
    "sock",
    "key",
    "wallet",
    "toothbrush",
    "hammer",
    "screwdriver",
    "toy car",
    "potted plant",
    "flower",
    "carrot",
    "strawberry",
    "dog",
    "cat",
    "bird",
    "remote control",
    "headphones",
    "watch",
    "lamp",
    "chair",
)
"""Everyday objects that are not in the catalog: pure negatives in training, and extra classes in the
calibration bank so a query for something absent from the catalog maps to "not here"."""


@dataclass(frozen=True)
class Description:
    """A phrase and what it asserts. None = unconstrained.

    colors / categories: sets of allowed values; size: one size class; background: the phrase is true
    of non-object proposals only (and of no object). A phrase with colors=categories=size=None and
    background=False asserts nothing (not produced). ``distractor``: true of nothing here.
    """

    text: str
    colors: frozenset[str] | None = None
    categories: frozenset[str] | None = None
    size: str | None = None
    background: bool = False
    distractor: bool = False

    def is_true_of(self, color: str | None, category: str | None, size: str | None) -> bool:
        """Truth for one ground-truth object; color=category=None means a background proposal."""
        if self.distractor:
            return False
        if category is None:
            return self.background
        if self.background:
            return False
        if self.colors is not None and color not in self.colors:
            return False
        if self.categories is not None and category not in self.categories:
            return False
        return self.size is None or self.size == size

    def names_pairs(self) -> set[tuple[str, str]]:
        """(colour, category) pairs the phrase names specifically (both constrained)."""
        if self.colors is None or self.categories is None:
            return set()
        return {(k, c) for k in self.colors for c in self.categories}


def _category_names(synonyms: dict[str, tuple[str, ...]], include_canonical: bool = True) -> dict[str, set[str]]:
    """phrase -> categories it names."""
    out: dict[str, set[str]] = {}
    for c in CATEGORIES:
        names = ((c,) if include_canonical else ()) + synonyms.get(c, ())
        for n in names:
            out.setdefault(n, set()).add(c)
    return out


def with_article(phrase: str) -> str:
    """"a red cube", "an orange cube"."""
    return ("an " if phrase[:1] in "aeiou" else "a ") + phrase


def color_words(color: str) -> tuple[str, ...]:
    return (color, *COLOR_SYNONYMS.get(color, ()))


def _object_descriptions(
    names: dict[str, set[str]],
    with_sizes: bool = True,
    with_articles: bool = True,
    colors: Sequence[str] = COLORS,
) -> list[Description]:
    out: list[Description] = []
    for n, cats in names.items():
        cs = frozenset(cats)
        out.append(Description(n, categories=cs))
        if with_articles:
            out.append(Description(with_article(n), categories=cs))
        if with_sizes:
            for s in SIZES:
                out.append(Description(f"{s} {n}", categories=cs, size=s))
        for k in colors:
            ks = frozenset([k])
            for w in color_words(k):
                out.append(Description(f"{w} {n}", colors=ks, categories=cs))
                if with_articles:
                    out.append(Description(with_article(f"{w} {n}"), colors=ks, categories=cs))
                if with_sizes:
                    for s in SIZES:
                        out.append(Description(f"{s} {w} {n}", colors=ks, categories=cs, size=s))
    return out


def _color_only_descriptions() -> list[Description]:
    out: list[Description] = []
    for k in COLORS:
        ks = frozenset([k])
        for w in color_words(k):
            for tpl in ("{w} object", "{w} thing", "something {w}", "{w} toy"):
                out.append(Description(tpl.format(w=w), colors=ks))
            out.append(Description(with_article(f"{w} object"), colors=ks))
            for s in ("small", "large"):
                out.append(Description(f"{s} {w} object", colors=ks, size=s))
    return out


def _dedupe(descs: Iterable[Description]) -> list[Description]:
    """One Description per text; a text produced twice with different predicates keeps the union of
    categories (e.g. "block" under cube and jenga block)."""
    by_text: dict[str, Description] = {}
    for d in descs:
        old = by_text.get(d.text)
        if old is None:
            by_text[d.text] = d
            continue
        if old.categories is not None and d.categories is not None and old.colors == d.colors and old.size == d.size:
            by_text[d.text] = Description(
                d.text, old.colors, old.categories | d.categories, old.size, old.background, old.distractor
            )
    return list(by_text.values())


def training_descriptions() -> list[Description]:
    """Every phrase used as a training text, with its predicate.

    Canonical category names and ``TRAIN_SYNONYMS`` x colour words x optional size / article;
    colour-only phrases; background phrases; distractor nouns (plain and coloured). Phrases naming a
    held-out colour x category pair are left out; no held-out or validation synonym appears.
    """
    names = _category_names(TRAIN_SYNONYMS)
    descs = _object_descriptions(names)
    descs += _color_only_descriptions()
    descs += [Description(t, background=True) for t in TRAIN_BACKGROUND_PHRASES]
    for n in DISTRACTOR_NOUNS:
        descs.append(Description(n, distractor=True))
        for k in COLORS:
            descs.append(Description(f"{k} {n}", distractor=True))
    held = set(UNTRAINED_COMBOS)
    descs = [d for d in _dedupe(descs) if not (d.names_pairs() & held)]
    check_training_texts([d.text for d in descs])
    return descs


def class_prompts(include_heldout: bool = True) -> list[tuple[str, str, str]]:
    """(text, colour, category) of the canonical "{colour} {category}" prompt of every grid pair."""
    held = set(HELDOUT_COMBOS)
    return [
        (f"{k} {c}", k, c)
        for c in CATEGORIES
        for k in COLORS
        if include_heldout or (k, c) not in held
    ]


def class_alias_texts(color: str, category: str, include_train_synonyms: bool = True) -> list[str]:
    """Phrasings of one (colour, category) class the calibration compares a query against: the
    canonical prompt, the class under every trained colour word and category synonym, and the bare
    category names (a query that names no colour fits every colour of its category)."""
    names = [category] + (list(TRAIN_SYNONYMS.get(category, ())) if include_train_synonyms else [])
    coloured = [f"{w} {n}" for w in color_words(color) for n in names]
    return list(dict.fromkeys([f"{color} {category}", *coloured, *names]))


def phrasings_for(color: str | None, category: str, synonyms: dict[str, tuple[str, ...]]) -> list[str]:
    """Query texts for an object from one synonym table: "{syn}" or "{colour} {syn}"."""
    out = []
    for syn in synonyms.get(category, ()):
        out.append(syn if color is None else f"{color} {syn}")
    return out


GENERIC_WORDS: frozenset[str] = frozenset(
    {"the", "a", "an", "one", "ones", "object", "objects", "thing", "things", "thingy", "something", "item", "it",
     "that", "this", "these", "those", "my", "your", "our", "his", "her", "their"}
)
"""Words that name no category (articles, determiners, possessives, generic nouns): a query made only of
these and colour words ("the red one", "my blue thing") names a colour."""


SIZE_WORDS: frozenset[str] = frozenset(
    {"small", "medium", "large", "big", "little", "tiny", "huge", "giant", "smaller", "larger", "bigger", "mini"}
)
"""Size adjectives: they name no category ("the big red one")."""

HEAD_GENERIC_WORDS: frozenset[str] = GENERIC_WORDS | {"toy", "toys", "piece", "pieces", "stuff"}
"""What :func:`category_head` drops besides colour and size words: words that name no category of their
own ("the blue toy" names a colour)."""


def category_head(phrase: str) -> str:
    """The words of a target phrase that name a kind of object: colour words, size words and generic
    words removed. "" when the phrase names only colour, size or nothing ("the big blue thing").

    "purple elephant" -> "elephant"; "red coffee cup" -> "coffee cup"; "small toy duck" -> "duck"."""
    _, rest = split_colour_words(phrase)
    words = [w for w in re.findall(r"[\w'-]+", rest.lower()) if w not in SIZE_WORDS and w not in HEAD_GENERIC_WORDS]
    return " ".join(words)


USE_NOUNS: dict[str, str] = {
    "plushie": "teddy bear",
    "plush": "teddy bear",
    "bath toy": "duck",
    "drinking vessel": "mug",
    "tin": "cylinder",
}
"""Operator words that name a catalog category by what the object is or is used for, where no category
name or trained synonym is part of the word (so :func:`known_name` cannot find one). Words only, written
from general usage; no held-out synonym or held-out phrasing word may be added here (that would grade
the rule on its own answers)."""

DIMINUTIVE_SUFFIXES: tuple[str, ...] = ("ling", "lette", "let", "ette", "kin", "sie", "sy", "ies", "ie", "ey", "y", "es", "s", "-ish", "ish")
"""Endings an operator adds to a name ("cuppy", "duckie", "boxlet", "cubey", "legos"): :func:`known_name`
reads a word with one of them as the name it was built from."""


def catalog_names() -> dict[str, frozenset[str]]:
    """Every name a catalog category goes by (its own name, trained synonyms, :data:`USE_NOUNS`) -> the
    categories it names ("block" names cube and jenga block)."""
    names = {n: set(cs) for n, cs in _category_names(TRAIN_SYNONYMS).items()}
    for n, c in USE_NOUNS.items():
        names.setdefault(n, set()).add(c)
    return {n: frozenset(cs) for n, cs in names.items()}


def _word_stems(word: str) -> list[str]:
    """The names a word may be a diminutive or plural of: suffix removed, then as is, with a doubled
    final consonant undone ("cuppy" -> "cup"), with a final "e" or "y" restored ("cubey" -> "cube",
    "teddie" -> "teddy"). Stems shorter than 3 letters are not tried."""
    out: list[str] = []
    for suffix in DIMINUTIVE_SUFFIXES:
        if not word.endswith(suffix) or len(word) - len(suffix) < 3:
            continue
        stem = word[: -len(suffix)]
        cands = [stem]
        if len(stem) >= 4 and stem[-1] == stem[-2] and stem[-1] not in "aeiou":
            cands.append(stem[:-1])
        cands += [c + "e" for c in list(cands)] + [c + "y" for c in list(cands)]
        out += [c for c in cands if len(c) >= 3]
    return list(dict.fromkeys(out))


def known_name(head: str, names: dict[str, frozenset[str]] | None = None) -> tuple[str, frozenset[str]] | None:
    """(the catalog name a head ends with, the categories it names), or None.

    A head (:func:`category_head`) names a catalog object when its last words are a name ("pizza box",
    "shiny mug", "toothbrush cup": in an English compound the last noun says what the thing is, the
    words before it are modifiers), or its last word is a diminutive or plural of one ("cuppy",
    "duckie", "boxlet", "legos"; :data:`DIMINUTIVE_SUFFIXES`). The longest such name wins ("coffee mug"
    over "mug"). A name followed by another noun is not found ("cup holder", "mug tree": the last noun
    says what it is), nor a head whose last word names nothing in the catalog ("purple elephant").
    """
    names = catalog_names() if names is None else names
    words = head.lower().split()
    if not words:
        return None
    for start in range(len(words)):
        tail = " ".join(words[start:])
        if tail in names:
            return tail, names[tail]
    last = words[-1]
    for stem in _word_stems(last):
        if stem in names:
            return stem, names[stem]
    return None


def grounded_phrase(phrase: str) -> str | None:
    """The phrase a model should score when ``phrase``'s head carries words around a known name: its
    colour words, its size words and the name (:func:`known_name`), e.g. "shiny red toothbrush cup" ->
    "red cup", "my little cuppy" -> "little cup"; None when the head is a name as it stands ("red coffee
    mug"), names no catalog object, has a modifier that names another category ("the cylindery block":
    then the words are read as a whole, by the model), or there is no head ("the red one")."""
    head = category_head(phrase)
    if not head:
        return None
    found = known_name(head)
    if found is None or found[0] == head:
        return None
    modifiers = head.split()[: -len(found[0].split())] if " ".join(head.split()[-len(found[0].split()):]) == found[0] else head.split()[:-1]
    for word in modifiers:
        other = known_name(word)
        if other is not None and not other[1] <= found[1]:
            return None  # a modifier names another category ("cylindery block"): the model reads the whole head
    colours, rest = split_colour_words(phrase)
    colour_words = [w for w in re.findall(r"[\w-]+", phrase.lower()) if any(w in color_words(k) for k in colours)]
    sizes = [w for w in re.findall(r"[\w'-]+", rest.lower()) if w in SIZE_WORDS]
    return " ".join(dict.fromkeys([*sizes, *colour_words, found[0]]))


NON_CATALOG_NOUNS: tuple[str, ...] = (
    "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck", "boat", "traffic light",
    "fire hydrant", "stop sign", "parking meter", "bench", "bird", "cat", "dog", "horse", "sheep", "cow",
    "elephant", "zebra", "giraffe", "backpack", "umbrella", "handbag", "tie", "suitcase", "frisbee", "skis",
    "snowboard", "kite", "baseball bat", "baseball glove", "skateboard", "surfboard", "tennis racket",
    "bottle", "wine glass", "fork", "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange",
    "broccoli", "carrot", "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant", "bed",
    "dining table", "toilet", "tv", "laptop", "computer mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator", "book", "clock", "vase", "scissors",
    "hair drier", "toothbrush",
)
"""The COCO detection classes less those the catalog has (cup, teddy bear, sports ball): everyday
things the embedded model was never trained to see. With :data:`DISTRACTOR_NOUNS` and the background
phrases they are the "known unknowns" a query's head noun is compared with: a head nearer one of them
than every catalog name is a category the model does not know (``perception.detector``). A fixed public
list, not chosen by looking at any query."""

VALIDATION_UNKNOWN_NOUNS: tuple[str, ...] = (
    "tomato", "candle", "wrench", "spider", "toothpaste", "lemon", "cookie", "stone", "coin", "battery",
    "nut", "tape", "cup holder", "pillow", "paper", "card", "coffee maker", "paper clip", "light bulb",
)
"""Nouns in no list above and no catalog category: with :data:`VALIDATION_SYNONYMS` they chose
:data:`UNKNOWN_MARGIN` (``tests/unit/test_perception_query.py`` re-measures it)."""

HELDOUT_UNKNOWN_NOUNS: tuple[str, ...] = (
    "guitar", "towel", "teapot", "plate", "soap", "egg", "rock", "shell", "ring", "bolt", "screw", "glove",
    "doll", "blanket", "envelope", "salt shaker", "rubber band", "tea bag",
)
"""Evaluation only (never used to choose anything), like :data:`HELDOUT_SYNONYMS`."""

UNKNOWN_MARGIN: float = 0.0
"""A head noun is unknown when its best MiniLM cosine with a catalog name (category or trained synonym)
falls more than this below its best cosine with a known unknown (:data:`NON_CATALOG_NOUNS`, the
distractor nouns, the background phrases), in the frozen MiniLM space (where held-out synonyms fared
better than in the embedded model's adapted one). Chosen on validation: the margin that accepts at least
90% of :data:`VALIDATION_SYNONYMS` and rejects the most :data:`VALIDATION_UNKNOWN_NOUNS`
(``tests/unit/test_perception_query.py`` re-measures both, and the held-out lists). An unknown noun that
passes is scored by the model as usual. A check on words, not on images: what it cannot tell apart
from a catalog name (a teapot from a mug) the model may still pick."""


def split_colour_words(query: str) -> tuple[frozenset[str], str]:
    """(palette colours the query names by a whole colour word, the query with those words removed).

    "the violet dice" -> ({"purple"}, "the dice"); "cube" -> (frozenset(), "cube").
    """
    text = query.lower()
    found: set[str] = set()
    for k in COLORS:
        for w in color_words(k):
            pattern = _word_pattern(w)
            if re.search(pattern, text):
                found.add(k)
                text = re.sub(pattern, " ", text)
    return frozenset(found), " ".join(text.split())


def names_a_category(rest: str) -> bool:
    """Whether the query's text left after its colour words holds anything but generic words."""
    return any(w not in GENERIC_WORDS for w in re.findall(r"[\w-]+", rest.lower()))


def _word_pattern(phrase: str) -> str:
    """A regex matching ``phrase`` as whole words (not inside "redwood" or "red-ish")."""
    return rf"(?<![\w-]){re.escape(phrase)}(?![\w-])"


def _word_in(phrase: str, text: str) -> bool:
    return re.search(_word_pattern(phrase), text) is not None


def check_training_texts(texts: Iterable[str]) -> None:
    """Raise ValueError if a text uses a held-out / validation synonym or names a held-out combo.

    Combos are checked by phrase: "{colour word} {category name or any synonym}" of a held-out pair.
    """
    forbidden_syn = [s for table in (HELDOUT_SYNONYMS, VALIDATION_SYNONYMS) for v in table.values() for s in v]
    all_names = _category_names({c: TRAIN_SYNONYMS.get(c, ()) + HELDOUT_SYNONYMS.get(c, ()) + VALIDATION_SYNONYMS.get(c, ()) for c in CATEGORIES})
    forbidden_combo = [
        f"{w} {n}"
        for k, c in UNTRAINED_COMBOS
        for w in color_words(k)
        for n, cats in all_names.items()
        if cats == {c}
    ]
    for t in texts:
        for s in forbidden_syn:
            if _word_in(s, t):
                raise ValueError(f"training text {t!r} uses held-out/validation synonym {s!r}")
        for s in forbidden_combo:
            if _word_in(s, t):
                raise ValueError(f"training text {t!r} names held-out combo {s!r}")


def is_heldout_combo(color: str, category: str) -> bool:
    return (color, category) in set(HELDOUT_COMBOS)


def is_validation_combo(color: str, category: str) -> bool:
    return (color, category) in set(VALIDATION_COMBOS)


def truth_matrix(
    descriptions: Sequence[Description],
    colors: Sequence[str | None],
    categories: Sequence[str | None],
    sizes: Sequence[str | None],
) -> npt.NDArray[np.bool_]:
    """(N objects, M descriptions) bool: description j is true of object i (category None = background)."""
    col_idx = {k: i for i, k in enumerate(COLORS)}
    cat_idx = {c: i for i, c in enumerate(CATEGORIES)}
    size_idx = {s: i for i, s in enumerate(SIZES)}
    m = len(descriptions)
    cmask = np.ones((m, len(COLORS)), bool)
    kmask = np.ones((m, len(CATEGORIES)), bool)
    smask = np.ones((m, len(SIZES)), bool)
    bg = np.zeros(m, bool)
    obj_ok = np.ones(m, bool)
    for j, d in enumerate(descriptions):
        if d.colors is not None:
            cmask[j] = [k in d.colors for k in COLORS]
        if d.categories is not None:
            kmask[j] = [c in d.categories for c in CATEGORIES]
        if d.size is not None:
            smask[j] = [s == d.size for s in SIZES]
        bg[j] = d.background and not d.distractor
        obj_ok[j] = not d.background and not d.distractor
    out = np.zeros((len(colors), m), bool)
    for i, (k, c, s) in enumerate(zip(colors, categories, sizes, strict=True)):
        if c is None:
            out[i] = bg
        elif k is None or s is None:
            raise ValueError(f"object {i} ({c}) needs a colour and a size class")
        else:
            out[i] = obj_ok & cmask[:, col_idx[k]] & kmask[:, cat_idx[c]] & smask[:, size_idx[s]]
    return out


def label_arrays(
    color_idx: npt.ArrayLike, category_idx: npt.ArrayLike, size_idx: npt.ArrayLike
) -> tuple[list[str | None], list[str | None], list[str | None]]:
    """Index arrays (category -1 = background) -> name lists for :func:`truth_matrix`."""
    cols, cats, sizes = [], [], []
    for k, c, s in zip(np.asarray(color_idx), np.asarray(category_idx), np.asarray(size_idx), strict=True):
        if int(c) < 0:
            cols.append(None)
            cats.append(None)
            sizes.append(None)
        else:
            cols.append(COLORS[int(k)])
            cats.append(CATEGORIES[int(c)])
            sizes.append(SIZES[int(s)])
    return cols, cats, sizes
