"""Attribute backend: each proposal described in words from measured facts, matched with MiniLM.

No image tower: the dominant colour (:func:`name_color`), the size class from the 3D box
(:func:`size_class`) and a coarse shape noun from the box and footprint (:func:`shape_word`) become
descriptions ("a small red cube"), embedded with the frozen MiniLM sentence model like the queries.
It cannot tell a duck from a teddy of the same colour; the embedded model is the default backend.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from perception.models.base import FloatArray, ProposalCrop, l2_normalize
from perception.models.minilm import MiniLMTextEncoder


def name_color(rgb_pixels: npt.ArrayLike) -> str:
    """Name the dominant colour of (N, 3) uint8 pixels of one flat-shaded object.

    Shading scales brightness, not hue, so the object's colour is read from its best-lit pixels (the
    brightest 30% by HSV value, median RGB), then named by hue / saturation / value rules over the
    palette's names (:data:`core.vocabulary.COLORS`).
    """
    px = np.asarray(rgb_pixels, dtype=np.uint8).reshape(-1, 3)
    if len(px) == 0:
        return "gray"
    value = px.max(axis=1)
    lit = px[value >= np.percentile(value, 70)]
    r, g, b = (np.median(lit, axis=0) / 255.0).tolist()
    mx, mn = max(r, g, b), min(r, g, b)
    v = mx
    s = 0.0 if mx <= 1e-6 else (mx - mn) / mx
    if v < 0.2:
        return "black"
    if s < 0.22 or (mx - mn) < 0.08:
        if v > 0.75:
            return "white"
        if v < 0.3:
            return "black"
        return "gray"
    if mx == r:
        hue = (60.0 * ((g - b) / (mx - mn))) % 360.0
    elif mx == g:
        hue = 60.0 * ((b - r) / (mx - mn)) + 120.0
    else:
        hue = 60.0 * ((r - g) / (mx - mn)) + 240.0
    if hue < 15 or hue >= 340:
        if v < 0.5 and s < 0.85:
            return "brown"
        if s < 0.55 and v > 0.6:
            return "pink"
        return "red"
    if hue < 42:
        return "brown" if v < 0.62 else "orange"
    if hue < 70:
        return "brown" if v < 0.45 else "yellow"
    if hue < 165:
        return "green"
    if hue < 255:
        return "blue"
    if hue < 295:
        return "purple"
    return "pink" if v > 0.55 else "purple"


def size_class(extents: npt.ArrayLike) -> str:
    """small (< 4 cm longest side), large (> 8 cm), else medium."""
    m = float(np.max(np.asarray(extents, dtype=np.float64)))
    return "small" if m < 0.04 else ("large" if m > 0.08 else "medium")


def shape_word(proposal: ObjectProposal) -> str:
    """A coarse shape noun from the oriented box and the footprint roundness."""
    ex, ey, ez = (float(x) for x in proposal.extents)
    a, b = max(ex, ey), min(ex, ey)
    dims = np.array([a, b, ez])
    biggest = float(dims.max())
    round_fp = False
    flat_top = 1.0
    pts = proposal.points
    if len(pts) >= 10:
        xy = (pts[:, :2] * 1e4).astype(np.float32)
        hull = cv2.convexHull(xy)
        hull_area = float(cv2.contourArea(hull)) / 1e8
        rect_area = max(a * b, 1e-9)
        round_fp = hull_area / rect_area < 0.86
        # Flat top: the points within 3 mm of the top spread over the whole footprint (cylinder, box);
        # a ball's near-top points stay close to its axis.
        top = pts[pts[:, 2] > pts[:, 2].max() - 0.003, :2]
        centre = proposal.center[:2]
        spread = float(np.percentile(np.linalg.norm(top - centre, axis=1), 95)) if len(top) else 0.0
        flat_top = spread / max(0.5 * a, 1e-6)
    if min(a, b, ez) < 0.35 * biggest:
        if ez < 0.35 * a:
            return "disc" if round_fp else "flat block"
        if b < 0.35 * max(a, ez):
            return "domino" if ez >= a else "thin block"
        return "long block" if a > ez else "tall block"
    if round_fp:
        if flat_top < 0.7 and abs(ez - a) < 0.3 * a:
            return "ball"
        return "cylinder"
    if dims.max() < 1.3 * dims.min():
        return "cube"
    return "tall block" if ez > a else "block"


_SHAPE_SYNONYMS: dict[str, tuple[str, ...]] = {
    "cube": ("cube", "block", "box"),
    "block": ("block", "box"),
    "ball": ("ball", "sphere"),
    "cylinder": ("cylinder", "can"),
    "disc": ("disc", "puck"),
    "flat block": ("flat block", "plate"),
    "thin block": ("thin block", "domino"),
    "domino": ("domino", "thin block"),
    "long block": ("long block", "bar"),
    "tall block": ("tall block", "box"),
}


def describe_proposal(proposal: ObjectProposal) -> tuple[str, list[str]]:
    """(headline description, all description variants) of a proposal from measured facts."""
    color = name_color(proposal.colors) if len(proposal.colors) else "gray"
    size = size_class(proposal.extents)
    shape = shape_word(proposal)
    headline = f"a {size} {color} {shape}"
    variants = [headline] + [f"a {color} {syn}" for syn in _SHAPE_SYNONYMS.get(shape, (shape,))]
    return headline, list(dict.fromkeys(variants))


class AttributeEncoder:
    """Proposals described in words (colour, size, shape) and embedded with frozen MiniLM.

    A crop's embedding is the normalised mean of its description variants' embeddings ("a small red
    cube", "a red cube", "a red block", "a red box").
    """

    logit_scale = 10.0

    def __init__(self, text_encoder: MiniLMTextEncoder | None = None) -> None:
        self.text = text_encoder if text_encoder is not None else MiniLMTextEncoder()
        self.name = f"attributes+{self.text.name}"
        self.embedding_dim = self.text.embedding_dim

    def embed_texts(self, texts: list[str]) -> FloatArray:
        return self.text.embed_texts(list(texts))

    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray:
        described = [describe_proposal(c.proposal) for c in crops]
        if not crops:
            return np.zeros((0, self.embedding_dim), dtype=np.float32)
        flat = [v for _, variants in described for v in variants]
        emb = self.text.embed_texts(flat)
        out, i = [], 0
        for _, variants in described:
            out.append(emb[i : i + len(variants)].mean(axis=0))
            i += len(variants)
        return l2_normalize(np.stack(out))
