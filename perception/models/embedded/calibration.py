"""The embedded model's calibration: a bank of classes, the query's truth per class, the posterior.

One threshold should mean the same for every wording, so the score is a probability against concrete
alternatives, not a cosine. A bank of classes (every colour x category of the palette, the background
prompts, everyday objects outside the catalog) gives each crop a posterior p(c | crop) =
softmax_c(s * cos(crop, class prompt)). The query is interpreted against the same bank in text space:
each class's agreement with the query is its best cosine over its phrasings (canonical prompt and
trained synonyms), and the query's truth for class c is t(c) = exp(tau * (agreement_c - max
agreement)), 1 for the classes the query fits best, near 0 for classes it contradicts. The score is
the expected truth of the query under the crop's posterior,

    score(crop, query) = sum_c p(c | crop) * t(c)          in [0, 1]

so "cube" accepts a red cube (every cube class fits "cube"), "red cube" rejects a blue cube (its
posterior sits on "blue cube", which "red cube" contradicts), and a query for an object absent from
the scene scores low on every crop.

Two refinements, each chosen on validation against the plain form above (``calibration.mode`` and
``calibration.posterior`` in ``embedded.json``): "factorised" truth reads colour words exactly and
compares only the rest of the query with category names (MiniLM blurs colour and category in short
phrases); the "neutral-category" posterior keeps p(colour) from the crop but takes p(category) from
the crop repainted gray (:func:`neutral_view`), because a category never trained in some colour (a
held-out pair) is otherwise vetoed by that colour. tau and the default threshold are fitted on
training-range validation scenes and validation synonyms (never on evaluation seeds or held-out
phrasings) and stored in ``embedded.json``.

Numpy only (no torch).
"""

from __future__ import annotations

import warnings
from typing import Any, Literal, get_args

import numpy as np
import numpy.typing as npt

from core import vocabulary as vocab

CalibrationMode = Literal["joint", "factorised"]
"""How a query's truth per class is read: the whole query against each class's phrasings ("joint"), or
colour words exactly and the rest against category names ("factorised")."""
PosteriorMode = Literal["joint", "neutral-category"]
"""How a crop's class posterior is formed: from the crop alone ("joint"), or its category part from the
crop's neutral repaint ("neutral-category")."""
CALIBRATION_MODES: tuple[CalibrationMode, ...] = get_args(CalibrationMode)
POSTERIOR_MODES: tuple[PosteriorMode, ...] = get_args(PosteriorMode)


def default_bank() -> dict[str, Any]:
    """The calibration classes: (label, kind, canonical prompt, phrasings) for every grid colour x
    category, every background prompt and every distractor noun. Stored in embedded.json at training."""
    classes: list[dict[str, Any]] = []
    for text, k, c in vocab.class_prompts(include_heldout=True):
        names = [c, *vocab.TRAIN_SYNONYMS.get(c, ())]
        classes.append(
            {"prompt": text, "kind": "object", "color": k, "category": c, "aliases": vocab.class_alias_texts(k, c), "names": names}
        )
    for t in vocab.BACKGROUND_PROMPTS:
        classes.append({"prompt": t, "kind": "background", "aliases": [t], "names": [t]})
    for n in vocab.DISTRACTOR_NOUNS:
        classes.append({"prompt": n, "kind": "distractor", "aliases": [n], "names": [n]})
    return {"classes": classes}


def softmax(x: npt.NDArray[np.float64], axis: int = -1) -> npt.NDArray[np.float64]:
    x = x - x.max(axis=axis, keepdims=True)
    e = np.exp(x)
    return e / e.sum(axis=axis, keepdims=True)


def query_truth(agreement: npt.NDArray[np.float64], tau: float) -> npt.NDArray[np.float64]:
    """Per-class truth of a query from its per-class agreement (best cosine over the class's phrasings)."""
    return np.exp(tau * (agreement - agreement.max()))


def expected_truth(
    crop_emb: npt.NDArray[np.float32],
    class_emb: npt.NDArray[np.float32],
    truth: npt.NDArray[np.float64],
    scale: float,
) -> npt.NDArray[np.float64]:
    """sum_c softmax_c(scale * cos(crop, class)) * truth_c for every crop row."""
    if len(crop_emb) == 0:
        return np.zeros(0)
    p = softmax(scale * (crop_emb.astype(np.float64) @ class_emb.astype(np.float64).T), axis=1)
    return np.clip(p @ truth, 0.0, 1.0)


LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)


def neutral_view(rgb: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_], reference: npt.ArrayLike) -> npt.NDArray[np.uint8]:
    """The crops repainted in one reference colour, shading kept: inside each mask,
    new = luma(pixel) / median luma of the mask x reference (rgb in [0, 1]); outside, unchanged.

    Training repaints crops the same way (``training.embedded.train.recolour``), so in the reference colour
    (gray, in no held-out pair) every category has been seen: its category evidence does not depend
    on which colours a category was rendered in.
    """
    if len(rgb) == 0:
        return rgb.copy()
    ref = np.asarray(reference, dtype=np.float32).reshape(1, 1, 1, 3)
    img = rgb.astype(np.float32) / 255.0
    luma = img @ LUMA
    masked = np.where(mask, luma, np.nan).reshape(len(rgb), -1)
    with warnings.catch_warnings():  # an empty mask gives an all-NaN row: its median falls back to 1
        warnings.simplefilter("ignore", RuntimeWarning)
        median = np.nanmedian(masked, axis=1)
    median = np.where(np.isfinite(median), median, 1.0).astype(np.float32)
    shade = luma / np.maximum(median, 0.02)[:, None, None]
    painted = np.clip(shade[..., None] * ref, 0.0, 1.0)
    out = np.where(mask[..., None], np.round(painted * 255.0), rgb).astype(np.uint8)
    return out


def factorised_posterior(
    p: npt.NDArray[np.float64],
    p_neutral: npt.NDArray[np.float64],
    object_rows: npt.NDArray[np.bool_],
    class_color: list[str | None],
    class_category: list[str | None],
) -> npt.NDArray[np.float64]:
    """p(class | crop) with the object part rebuilt as p(object) x p(colour | object) x p(category |
    object, neutral view): colour from the crop as it is, category from its neutral repaint. Rows of
    ``p`` / ``p_neutral`` are crops; non-object classes keep ``p``."""
    out = p.copy()
    obj = np.flatnonzero(object_rows)
    colours = sorted({str(class_color[i]) for i in obj})
    categories = sorted({str(class_category[i]) for i in obj})
    # One-hot maps object class -> its colour / its category, so the marginals are two products.
    to_colour = np.zeros((len(obj), len(colours)))
    to_colour[np.arange(len(obj)), [colours.index(str(class_color[i])) for i in obj]] = 1.0
    to_category = np.zeros((len(obj), len(categories)))
    to_category[np.arange(len(obj)), [categories.index(str(class_category[i])) for i in obj]] = 1.0
    p_obj = p[:, obj].sum(axis=1)
    p_col = p[:, obj] @ to_colour
    p_cat = p_neutral[:, obj] @ to_category
    p_col /= np.maximum(p_col.sum(axis=1, keepdims=True), 1e-12)
    p_cat /= np.maximum(p_cat.sum(axis=1, keepdims=True), 1e-12)
    out[:, obj] = p_obj[:, None] * (p_col @ to_colour.T) * (p_cat @ to_category.T)
    return out
