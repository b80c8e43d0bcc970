"""Open-vocabulary detection: geometric proposals named by a vision-language encoder.

Scoring. For each proposal i with crop embedding v_i and the target phrase embedding t (both unit):

    similarity_i = cos(v_i, t)
    score_i      = softmax_j(s * cos(v_i, p_j))[query],   p = [t, background prompts...]

i.e. P(query | crop) against the background alternatives ("table", "background", ...), with the
encoder's ``logit_scale`` s as inverse temperature. The score lies in [0, 1] and means the same for every
query; ``threshold`` applies to it. Relations from the parse are resolved in 3D by
:func:`perception.spatial.resolve` (left/right along the camera's right axis, near/far by distance
from the camera, size by 3D box volume, "next to / left of X" against the reference X found by
running X as a query of its own on the same crop embeddings, "in the tray" against ``regions``). They
choose among the candidates that plausibly are the target: the detections above threshold whose
likelihood relative to the best match, exp(s * (similarity - best similarity)), is at least
``relation_pool`` (for a calibrated encoder every detection above threshold, its score weighing each
one's chance of being the one asked for: :func:`perception.spatial.nth_target_probabilities`). The
relation's winner comes first; a relation no candidate
satisfies leaves no detection, and ``DetectionResult.relation_notes`` says why. The background softmax
says "is this the query rather than the table?"; it does not separate a blue cube from a red one for
"red cube" (both beat "table"): rank order and the relative likelihood do that.

Encoder capabilities (the protocols of :mod:`perception.models.base`, all optional): a
:class:`~perception.models.base.CalibratedScorer` supplies its own calibrated score (the embedded
model's class bank); it replaces the background softmax, while ``similarity`` stays the raw cosine. A
:class:`~perception.models.base.DefaultThreshold` supplies the threshold used when none is passed; an
explicit ``threshold`` argument always wins (without either, 0.5). A
:class:`~perception.models.base.FrameLevelDetector` (OWLv2) replaces the crops: one image pass per
frame, its own boxes matched to the proposals, its own sigmoid score. A
:class:`~perception.models.base.ClassBankPosterior` reads "red object" as the bank's red classes.

Unknown categories. An encoder with a closed vocabulary (a class bank: the embedded model) cannot name
what it was never trained on, and its calibrated score is relative to its bank, so a query for an
unknown kind ("banana", "the purple elephant") could land on the nearest known class and pick it
confidently. :class:`VocabularyCheck` reads the query's head noun (:func:`core.vocabulary.category_head`:
colour, size and generic words removed); a head that ends with a catalog name, or a diminutive or plural
of one (:func:`core.vocabulary.known_name`: "the shiny pizza box", "my cuppy") is known whatever words
come before the name; any other head is compared it in MiniLM space with the bank's catalog names and
with known unknowns (:data:`core.vocabulary.NON_CATALOG_NOUNS`, the bank's distractor and background
names); nearer a known unknown (by :data:`core.vocabulary.UNKNOWN_MARGIN`) it is unknown: ``detect``
raises :class:`~perception.query.UnknownCategoryError` with a message for the operator, and
``detect_many`` answers that query with no detection and the message in ``relation_notes``. Synonyms
("coffee cup") pass; a query that names only colour, size or position ("the blue object", "the biggest
thing") has no head and always passes.

Words around a known name. A head that ends with a catalog name after other words ("the toothbrush cup",
"the small red bricky thing") is scored as the name: an encoder without a calibrated score sees
:func:`core.vocabulary.grounded_phrase` (colour, size and the name: "red cup"); the embedded model's
calibrated score takes the name and colour as the hard part and lets the other words only choose among
the categories the name allows (:meth:`~perception.models.embedded.EmbeddedEncoder.query_truth`). So an
unknown modifier cannot send the query to a distractor class ("toothbrush") and zero every score.

Nothing matches. When no proposal clears the threshold, ``DetectionResult.closest`` names the proposals
nearest the query, best first, each by what the model sees in it (its most probable colour x category
class of the bank, or for an encoder without a bank the best of the catalog's "{colour} {category}"
prompts) with its score for the query: ranked by that score (to two decimals), ties by how close the
name is to the query in text space (so "the purple mug" with no purple mug in sight names the red mug
first). :data:`CLOSEST_NAMED` of them.

Contrast normalisation (``clahe=True``): the RGB image is equalised (CLAHE on the L channel of Lab)
before crops are cut, for the low-light limits the seed lists; geometry and masks are unaffected.

Concurrency: a :class:`Detector` may be shared by threads; everything a call produces (timings,
encoder passes) comes back in its results. ``detect_many`` embeds the queries' text on one worker
thread the detector owns while the geometry runs; :meth:`Detector.close` (or ``with Detector(...)``)
shuts it down.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass, replace
from types import TracebackType
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from core import vocabulary as vocab
from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse, Relation
from core.frames import RGBDFrame
from perception.models.base import (
    CalibratedScorer,
    ClassBankPosterior,
    CountsForwardPasses,
    DefaultThreshold,
    FrameLevelDetector,
    PreferredCropSize,
    ProposalCrop,
    ScaledSimilarity,
    VisionLanguageEncoder,
    make_crops,
)
from perception.models.minilm import MiniLMTextEncoder
from perception.proposals import ProposalConfig, ProposalSet, RayCache, propose_objects
from perception.query import QueryError, UnknownCategoryError, parse_query
from perception.spatial import Region, resolve
from perception.white_balance import apply_gains, balanced_proposals, support_reference, table_gains

GENERIC_PHRASES = frozenset({"object", "objects", "thing", "things", "item", "items", "one"})
"""Target phrases that name no kind: every proposal matches them."""

DEFAULT_BACKGROUND_PROMPTS: tuple[str, ...] = vocab.BACKGROUND_PROMPTS
"""The alternatives a query competes with in the background softmax ("table", "robot arm", ...)."""

DEFAULT_LOGIT_SCALE = 10.0
"""Inverse temperature for an encoder that states none."""

ReferenceLookup = Callable[[str], ObjectProposal | None]

CLOSEST_NAMED = 3
"""How many proposals a no-match result names (``DetectionResult.closest``)."""


def clahe_rgb(rgb: npt.NDArray[np.uint8], clip_limit: float = 2.0, tile: int = 8) -> npt.NDArray[np.uint8]:
    """Contrast-limited adaptive histogram equalisation of the lightness (Lab L) of an RGB image."""
    lab = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2LAB)
    eq = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(tile, tile))
    lab[..., 0] = eq.apply(lab[..., 0])
    return np.asarray(cv2.cvtColor(lab, cv2.COLOR_LAB2RGB), dtype=np.uint8)


COLOUR_DELTA_E = 10.0
"""Spread (CIELAB delta E) of the measured-colour posterior: chosen on development scenes (random object
ids 0-899, seeds 4000-4009): the median pixel's nearest rendered palette colour names 92% of unseen
objects and 100% of catalog ones as the sim's ground truth does."""


def srgb_to_lab(rgb: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """CIELAB (D65) of sRGB colours in [0, 1], shape (..., 3) (the conversion the sim names colours with)."""
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = linear @ m.T / np.array([0.95047, 1.0, 1.08883])
    d = 6.0 / 29.0
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d * d) + 4.0 / 29.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])], axis=-1)


def rendered_palette(encoder: object) -> dict[str, tuple[float, float, float]] | None:
    """The palette as rendered (colour name -> rgb in [0, 1]) that an encoder's config stores (the
    embedded model's, measured on its training renders), or None."""
    config = getattr(encoder, "config", None)
    palette = config.get("palette") if isinstance(config, dict) else None
    if not isinstance(palette, dict) or not palette:
        return None
    out = {str(k): (float(v[0]), float(v[1]), float(v[2])) for k, v in palette.items() if k in vocab.COLORS and len(v) == 3}
    return out or None


def measured_colour_posterior(
    pixels: list[npt.NDArray[np.uint8]], palette: dict[str, tuple[float, float, float]], delta_e: float = COLOUR_DELTA_E
) -> npt.NDArray[np.float64]:
    """(N, len(palette)) p(colour) per proposal from its pixels ((M, 3) uint8 each): a Gaussian over the
    CIELAB distances of the median pixel to each rendered palette colour, in the palette's order."""
    lab = srgb_to_lab(np.array(list(palette.values()), dtype=np.float64))
    out = np.full((len(pixels), len(palette)), 1.0 / max(len(palette), 1))
    for i, px in enumerate(pixels):
        px = np.asarray(px, dtype=np.float64).reshape(-1, 3)
        if len(px) == 0:
            continue
        d = np.linalg.norm(lab - srgb_to_lab(np.median(px, axis=0) / 255.0), axis=1)
        logit = -0.5 * (d / delta_e) ** 2
        e = np.exp(logit - logit.max())
        out[i] = e / e.sum()
    return out


def relation_pool(detections: list[Detection], pool: float, logit_scale: float, calibrated: bool) -> list[int]:
    """Indices of the detections that plausibly are the target (see the module doc)."""
    if not detections:
        return []
    if calibrated:
        return list(range(len(detections)))
    best = max(d.similarity for d in detections)
    return [i for i, d in enumerate(detections) if np.exp(logit_scale * (d.similarity - best)) >= pool]


def forward_passes(encoder: object) -> int | None:
    """The encoder's image forward-pass counter, if it keeps one."""
    return int(encoder.image_forward_calls) if isinstance(encoder, CountsForwardPasses) else None


def logit_scale_of(encoder: object) -> float:
    """The encoder's inverse temperature (:data:`DEFAULT_LOGIT_SCALE` if it states none)."""
    return float(encoder.logit_scale) if isinstance(encoder, ScaledSimilarity) else DEFAULT_LOGIT_SCALE


class VocabularyCheck:
    """Whether a query's head noun names a kind of object a class-bank encoder knows (see the module).

    known: the catalog names (categories and trained synonyms) of the bank's object classes; rejects:
    its distractor and background names plus :data:`core.vocabulary.NON_CATALOG_NOUNS`. Heads are
    compared in the frozen MiniLM space (the encoder's ``text`` tower when it has one, else its own
    text embedding), where the margin was chosen. Thread-safe; the names are embedded on first use.
    """

    def __init__(self, categories: list[str], known: list[str], rejects: list[str], background: list[str],
                 embed: Callable[[list[str]], npt.NDArray[np.float32]], margin: float = vocab.UNKNOWN_MARGIN) -> None:
        self.categories = list(dict.fromkeys(categories))
        self.known = list(dict.fromkeys(known))
        self.rejects = [r for r in dict.fromkeys(rejects) if r not in set(self.known)]
        self.background = set(background)
        self.margin = float(margin)
        self._embed = embed
        self._lock = threading.Lock()
        self._known_emb: npt.NDArray[np.float64] | None = None
        self._reject_emb: npt.NDArray[np.float64] | None = None

    @classmethod
    def for_encoder(cls, encoder: object) -> VocabularyCheck | None:
        """The check for an encoder with a class bank of named object classes, else None (an open
        vocabulary such as CLIP's has no list of what it knows)."""
        if not isinstance(encoder, ClassBankPosterior) or not isinstance(encoder.bank, dict):
            return None
        classes = [c for c in encoder.bank.get("classes") or [] if isinstance(c, dict)]
        objects = [c for c in classes if c.get("kind") == "object" and c.get("category")]
        if not objects:
            return None
        known = [str(n) for c in objects for n in (c.get("names") or [c["category"]])]
        others = [c for c in classes if c.get("kind") != "object"]
        background = [str(n) for c in others if c.get("kind") == "background" for n in (c.get("names") or [c.get("prompt", "")])]
        rejects = [str(n) for c in others for n in (c.get("names") or [c.get("prompt", "")])] + list(vocab.NON_CATALOG_NOUNS)
        tower = getattr(encoder, "text", None)
        embed = tower.embed_texts if isinstance(tower, MiniLMTextEncoder) else cast("VisionLanguageEncoder", encoder).embed_texts
        return cls([str(c["category"]) for c in objects], known, [r for r in rejects if r], background, embed)

    def _unit(self, texts: list[str]) -> npt.NDArray[np.float64]:
        e = np.asarray(self._embed(texts), dtype=np.float64)
        return e / np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-12)

    def _tables(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        with self._lock:
            if self._known_emb is None or self._reject_emb is None:
                self._known_emb = self._unit(self.known)
                self._reject_emb = self._unit(self.rejects)
            return self._known_emb, self._reject_emb

    def nearest(self, head: str) -> tuple[float, float, str, str]:
        """(best cosine with a catalog name, best with a known unknown, those two names)."""
        known, rejects = self._tables()
        q = self._unit([head])[0]
        ck, cr = known @ q, rejects @ q
        i, j = int(np.argmax(ck)), int(np.argmax(cr))
        return float(ck[i]), float(cr[j]), self.known[i], self.rejects[j]

    def unknown(self, phrase: str) -> str | None:
        """The operator message when ``phrase`` (a target phrase) names a kind the model does not
        know, else None."""
        head = vocab.category_head(phrase)
        if not head or vocab.known_name(head) is not None:
            return None  # no head, or one that ends with a catalog name ("the pizza box", "the cuppy")
        best_known, best_reject, _, reject_name = self.nearest(head)
        if best_known >= best_reject - self.margin:
            return None
        names = ", ".join(self.categories[:-1]) + f" and {self.categories[-1]}" if len(self.categories) > 1 else self.categories[0]
        if reject_name in self.background:
            lead = f"'{head}' is not an object I can pick"
        else:
            article = vocab.with_article(head).split(" ", 1)[0]
            lead = f"I don't know what {article} '{head}' looks like"
        return (
            f"{lead}: I know {names} by name, and any object by its colour, size or position "
            "('the blue object', 'the biggest thing', 'the one nearest the tray')."
        )


@dataclass
class PreparedFrame:
    """What every query on one frame shares: the proposals, their crops and the encoder's features.

    features: the crop embeddings (N, D), or a frame-level backend's per-frame state (OWLv2; then
    ``crops`` is empty). timings_ms: "proposals" and "encode". encoder_passes: image-encoder forward
    passes this preparation cost.
    """

    proposals: ProposalSet
    crops: list[ProposalCrop]
    features: Any
    timings_ms: dict[str, float]
    encoder_passes: int
    white_balance_gains: tuple[float, float, float] | None = None
    """The (r, g, b) gains the crops and the proposals' colours were corrected by (None: none applied)."""


class Detector:
    """Proposals + encoder + calibrated scores for text queries over one RGB-D frame.

    clahe: equalise the image's contrast before encoding. white_balance: correct the camera's exposure
    and colour cast from the table's colour before encoding, when the encoder's weights say how the
    table looked in training (:mod:`perception.white_balance`). overlap_text: in ``detect_many``, embed the
    queries' phrases on the detector's worker thread while proposals and crops are computed. regions:
    named world-frame regions ((lo, hi) corners) that "in the <name>" resolves against, e.g.
    ``{"tray": ((x0, y0, z0), (x1, y1, z1))}``. check_vocabulary: refuse queries for kinds of object a
    class-bank encoder does not know (:class:`VocabularyCheck`; ``vocabulary`` is None without one).
    """

    def __init__(
        self,
        encoder: VisionLanguageEncoder,
        threshold: float | None = None,
        proposal_config: ProposalConfig | None = None,
        background_prompts: tuple[str, ...] = DEFAULT_BACKGROUND_PROMPTS,
        crop_context: float = 0.15,
        relation_pool: float = 0.3,
        clahe: bool = False,
        white_balance: bool = True,
        regions: dict[str, Region] | None = None,
        overlap_text: bool = True,
        check_vocabulary: bool = True,
    ) -> None:
        self.encoder = encoder
        self.vocabulary = VocabularyCheck.for_encoder(encoder) if check_vocabulary else None
        self.overlap_text = bool(overlap_text)
        if threshold is None and isinstance(encoder, DefaultThreshold):
            threshold = encoder.default_threshold
        self.threshold = float(threshold) if threshold is not None else 0.5
        self.proposal_config = proposal_config if proposal_config is not None else ProposalConfig()
        self.background_prompts = tuple(background_prompts)
        self.crop_context = crop_context
        self.relation_pool = relation_pool
        self.clahe = bool(clahe)
        self.support_rgb = support_reference(getattr(encoder, "config", None)) if white_balance else None
        self.regions: dict[str, Region] = dict(regions or {})
        self.rays = RayCache()
        self._executor: ThreadPoolExecutor | None = None
        self._executor_lock = threading.Lock()
        self._closed = False

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        """Shut the text worker down (waits for a prefetch in flight). Idempotent; detection still
        works afterwards, with the text embedded on the caller's thread."""
        with self._executor_lock:
            self._closed = True
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=True)

    def __enter__(self) -> Detector:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def _submit_prefetch(self, parses: list[QueryParse]) -> Future[None] | None:
        """The text prefetch on the worker thread (started on first use), or None once closed."""
        with self._executor_lock:
            if self._closed:
                return None
            if self._executor is None:
                self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="detector-text")
            return self._executor.submit(self.prefetch_texts, parses)

    # ------------------------------------------------------------------ encoder facts
    @property
    def backend(self) -> str:
        return str(self.encoder.name)

    @property
    def calibrated(self) -> bool:
        return isinstance(self.encoder, CalibratedScorer | FrameLevelDetector)

    @property
    def logit_scale(self) -> float:
        return logit_scale_of(self.encoder)

    def _crop_size(self) -> int | None:
        if isinstance(self.encoder, PreferredCropSize) and self.encoder.image_size:
            return int(self.encoder.image_size)
        return None

    def _encoder_frame(self, frame: RGBDFrame, gains: np.ndarray | None = None) -> RGBDFrame:
        """The frame the encoder sees: white-balanced by ``gains``, then contrast-normalised when ``clahe``."""
        rgb = frame.rgb if gains is None else apply_gains(frame.rgb, gains)
        if self.clahe:
            rgb = clahe_rgb(rgb)
        return frame if rgb is frame.rgb else replace(frame, rgb=rgb)

    def unknown_category(self, query: str | QueryParse) -> str | None:
        """The operator message when the query's target names a kind of object this detector's model
        does not know (see the module), else None. Raises QueryError on an invalid query."""
        if self.vocabulary is None:
            return None
        parse = parse_query(query) if isinstance(query, str) else query
        return self.vocabulary.unknown(parse.target_phrase)

    # ------------------------------------------------------------------ per frame
    def prepare(self, frame: RGBDFrame, proposal_config: ProposalConfig | None = None) -> PreparedFrame:
        """Proposals, crops and crop embeddings of a frame (shared by every query on it)."""
        t0 = time.perf_counter()
        pset = propose_objects(frame, proposal_config or self.proposal_config, self.rays)
        gains = table_gains(pset.table_rgb, self.support_rgb)
        if gains is not None:
            pset = replace(pset, proposals=balanced_proposals(pset.proposals, gains))
        t1 = time.perf_counter()
        before = forward_passes(self.encoder)
        crops: list[ProposalCrop] = []
        if isinstance(self.encoder, FrameLevelDetector):  # one image pass, boxes matched to proposals
            features = self.encoder.frame_features(self._encoder_frame(frame, gains).rgb, pset.proposals)
            fallback_passes = 1
        else:
            crops = make_crops(self._encoder_frame(frame, gains), pset.proposals, context=self.crop_context, size=self._crop_size())
            features = self.encoder.embed_crops(crops) if crops else np.zeros((0, 1), np.float32)
            fallback_passes = int(bool(crops))
        after = forward_passes(self.encoder)
        passes = after - before if before is not None and after is not None else fallback_passes
        t2 = time.perf_counter()
        timings = {"proposals": (t1 - t0) * 1e3, "encode": (t2 - t1) * 1e3}
        applied = None if gains is None else (float(gains[0]), float(gains[1]), float(gains[2]))
        return PreparedFrame(pset, crops, features, timings, passes, applied)

    def score(
        self, crop_emb: Any, parse: QueryParse, proposals: list[ObjectProposal] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(calibrated scores, raw cosines) of every crop for the parsed query."""
        return self.score_phrase(crop_emb, parse.target_phrase, proposals)

    def score_phrase(
        self, crop_emb: Any, phrase: str, proposals: list[ObjectProposal] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(calibrated scores, raw cosines) of every crop for one target phrase.

        ``crop_emb``: the crop embeddings, or a frame-level backend's state (:attr:`PreparedFrame.features`).
        A generic noun alone ("object", "thing", "item": what the parser leaves of "the leftmost
        one") names no kind of object: every proposal is one (geometry found it standing on the
        table), so every proposal scores 1 and the relations alone choose. A generic noun with colour
        words ("the blue object") and the crops' ``proposals`` at hand, with an encoder that knows its
        rendered palette: see :meth:`_measured_colour_scores`.
        """
        if phrase.strip().lower() in GENERIC_PHRASES:
            n = len(crop_emb)
            return np.ones(n), np.ones(n)
        words = phrase.strip().lower().split()
        if len(words) >= 2 and words[-1] in GENERIC_PHRASES and isinstance(crop_emb, np.ndarray):
            measured = self._measured_colour_scores(crop_emb, words[:-1], proposals)
            if measured is not None:
                return measured, measured
            generic = self._generic_head_scores(crop_emb, words[:-1])
            if generic is not None:
                return generic, generic
        if not isinstance(self.encoder, CalibratedScorer):
            phrase = vocab.grounded_phrase(phrase) or phrase  # the calibrated scorer reads the modifiers itself
        if isinstance(self.encoder, FrameLevelDetector) and not isinstance(crop_emb, np.ndarray):
            scores, _iou = self.encoder.proposal_scores(crop_emb, phrase)  # OWL: box scores matched to proposals
            return np.asarray(scores, np.float64), np.asarray(scores, np.float64)
        texts = [phrase, *self.background_prompts]
        text_emb = self.encoder.embed_texts(texts)
        if len(crop_emb) == 0:
            return np.zeros(0), np.zeros(0)
        cos = crop_emb @ text_emb.T  # (N, 1 + B)
        if isinstance(self.encoder, CalibratedScorer):
            scores = np.asarray(self.encoder.calibrated_scores(crop_emb, phrase), dtype=np.float64).reshape(-1)
            return scores, cos[:, 0].astype(np.float64)
        logits = self.logit_scale * cos
        logits -= logits.max(axis=1, keepdims=True)
        prob = np.exp(logits)
        prob /= prob.sum(axis=1, keepdims=True)
        return prob[:, 0].astype(np.float64), cos[:, 0].astype(np.float64)

    def _measured_colour_scores(
        self, crop_emb: np.ndarray, modifiers: list[str], proposals: list[ObjectProposal] | None
    ) -> np.ndarray | None:
        """"the blue object": the probability that each proposal's measured colour is one the query
        names, times the encoder's probability that it is not background. None when the modifiers are
        not all colour words, the proposals are not given or the encoder has no rendered palette.

        The embedded model reads colour well on the catalog's objects but was trained on the palette's
        exact colours only; an unseen object's colour lies anywhere between them, and its name is the
        nearest palette colour. So the colour is measured: the median of the proposal's pixels, compared
        in CIELAB with the palette as the sim renders it (stored with the weights), a Gaussian over the
        distances (:data:`COLOUR_DELTA_E`) as the posterior (:func:`measured_colour_posterior`)."""
        encoder = self.encoder
        if proposals is None or len(proposals) != len(crop_emb) or not isinstance(encoder, ClassBankPosterior):
            return None
        palette = rendered_palette(encoder)
        if palette is None:
            return None
        colours, rest = vocab.split_colour_words(" ".join(modifiers))
        if not colours or rest.strip():
            return None
        names = list(palette)
        post = measured_colour_posterior([p.colors for p in proposals], palette)
        wanted = np.array([n in colours for n in names], dtype=np.float64)
        colour_p = post @ wanted
        not_background = np.ones(len(proposals))
        bank = encoder.bank if isinstance(encoder.bank, dict) else {}
        kinds = [c.get("kind") for c in bank.get("classes") or []]
        if kinds and len(crop_emb):
            p = np.asarray(encoder.class_posterior(crop_emb), dtype=np.float64)
            if p.shape[1] == len(kinds):
                not_background = 1.0 - p[:, [k == "background" for k in kinds]].sum(axis=1)
        return np.clip(colour_p * not_background, 0.0, 1.0)

    def _generic_head_scores(self, crop_emb: np.ndarray, modifiers: list[str]) -> np.ndarray | None:
        """"red object" with an encoder that scores against a class bank (the embedded model): the
        posterior mass of the object classes whose prompt contains every modifier word. None when the
        encoder has no bank (CLIP and the attribute encoder read "red object" directly)."""
        encoder = self.encoder
        if not isinstance(encoder, ClassBankPosterior) or not isinstance(encoder.bank, dict) or len(crop_emb) == 0:
            return None
        classes = encoder.bank.get("classes") or []
        truth = np.array(
            [
                1.0 if c.get("kind") == "object" and all(m in str(c.get("prompt", "")).split() for m in modifiers) else 0.0
                for c in classes
            ]
        )
        if not truth.any():
            return None  # the modifiers name nothing the bank knows: let the encoder read the phrase
        p = np.asarray(encoder.class_posterior(crop_emb), dtype=np.float64)
        if p.shape[1] != len(truth):
            return None
        return np.clip(p @ truth, 0.0, 1.0)

    # ------------------------------------------------------------------ ranking + relations
    def resolve_relations(
        self,
        kept: list[Detection],
        relations: list[Relation],
        cam_to_world: np.ndarray,
        reference: ReferenceLookup | None = None,
        regions: Mapping[str, Region] | None = None,
        calibrated: bool | None = None,
    ) -> tuple[list[Detection], list[str]]:
        """``kept`` (above threshold, best first) re-ordered by ``relations``: the relation's winner
        first, then the rest in their order; no detection when a relation fails. Also the notes.

        The candidates are the :func:`relation_pool` of ``kept`` (``calibrated`` defaults to this
        detector's encoder's). regions: named regions (default the detector's own).
        """
        is_calibrated = self.calibrated if calibrated is None else calibrated
        pool = relation_pool(kept, self.relation_pool, self.logit_scale, is_calibrated)
        fits = [kept[i].score for i in pool] if is_calibrated else None
        res = resolve([kept[i].proposal for i in pool], relations, cam_to_world, reference,
                      dict(self.regions if regions is None else regions), fits)
        if res.failed:
            return [], res.notes
        ordered = [pool[i] for i in res.order]
        rest = [i for i in range(len(kept)) if i not in ordered]
        return [kept[i] for i in ordered + rest], res.notes

    def rank(
        self,
        parse: QueryParse,
        proposals: list[ObjectProposal],
        scores: np.ndarray,
        sims: np.ndarray,
        cam_to_world: np.ndarray,
        reference: ReferenceLookup | None = None,
        regions: Mapping[str, Region] | None = None,
    ) -> tuple[list[Detection], list[Detection], list[str]]:
        """(detections above threshold with relations applied, all scored proposals, relation notes)."""
        all_scores = [
            Detection(proposal=p, query=parse.text, score=float(s), similarity=float(c))
            for p, s, c in zip(proposals, scores, sims, strict=True)
        ]
        all_scores.sort(key=lambda d: (d.score, d.similarity), reverse=True)
        kept = [d for d in all_scores if d.score >= self.threshold]
        relations = parse.structured()
        if not relations or not kept:
            notes = [f"{r.describe()}: no candidate above threshold" for r in relations] if relations else []
            return kept, all_scores, notes
        ordered, notes = self.resolve_relations(kept, relations, cam_to_world, reference, regions)
        return ordered, all_scores, notes

    def _reference_lookup(
        self,
        frame: RGBDFrame,
        proposals: list[ObjectProposal],
        crop_emb: Any,
        depth: int = 1,
        regions: Mapping[str, Region] | None = None,
    ) -> ReferenceLookup:
        """phrase -> the best proposal for it (its own relations applied), or None below threshold."""

        def lookup(phrase: str) -> ObjectProposal | None:
            try:
                parse = parse_query(phrase)
            except QueryError:  # an unparsable reference just is not found
                return None
            if self.unknown_category(parse) is not None:  # nor is one the model cannot know
                return None
            scores, sims = self.score_phrase(crop_emb, parse.target_phrase, proposals)
            ref = self._reference_lookup(frame, proposals, crop_emb, depth - 1, regions) if depth > 0 else None
            kept, _, _ = self.rank(parse, proposals, scores, sims, frame.cam_to_world, ref, regions)
            return kept[0].proposal if kept else None

        return lookup

    def _result(
        self,
        frame: RGBDFrame,
        query: str,
        prepared: PreparedFrame,
        t_start: float,
        regions: Mapping[str, Region] | None = None,
    ) -> DetectionResult:
        parse = parse_query(query)
        pset = prepared.proposals
        unknown = self.unknown_category(parse)
        if unknown is not None:
            t = dict(prepared.timings_ms)
            t["total"] = (time.perf_counter() - t_start) * 1e3
            return DetectionResult(
                parse=parse, detections=[], proposals=pset.proposals, scene_points=pset.scene_points,
                scene_colors=pset.scene_colors, scene_segment=pset.scene_segment, threshold=self.threshold,
                backend=self.backend, timings_ms=t, relation_notes=[unknown], encoder_passes=prepared.encoder_passes,
                white_balance_gains=prepared.white_balance_gains,
            )
        t0 = time.perf_counter()
        scores, sims = self.score(prepared.features, parse, pset.proposals)
        text_ms = (time.perf_counter() - t0) * 1e3
        kept, all_scores, notes = self.rank(
            parse, pset.proposals, scores, sims, frame.cam_to_world,
            self._reference_lookup(frame, pset.proposals, prepared.features, regions=regions),
            regions,
        )
        closest: list[tuple[str, float]] = []
        t_closest = 0.0
        if not kept and all_scores:
            t1 = time.perf_counter()
            closest = self.closest(parse.target_phrase, all_scores, pset.proposals, prepared.features)
            t_closest = (time.perf_counter() - t1) * 1e3
        t = dict(prepared.timings_ms)
        t["encode"] = t.get("encode", 0.0) + text_ms
        t["text"] = text_ms
        if closest:
            t["closest"] = t_closest
        t["total"] = (time.perf_counter() - t_start) * 1e3
        return DetectionResult(
            parse=parse,
            detections=kept,
            proposals=pset.proposals,
            scene_points=pset.scene_points,
            scene_colors=pset.scene_colors,
            scene_segment=pset.scene_segment,
            threshold=self.threshold,
            backend=self.backend,
            timings_ms=t,
            all_scores=all_scores,
            relation_notes=notes,
            encoder_passes=prepared.encoder_passes,
            closest=closest,
            white_balance_gains=prepared.white_balance_gains,
        )

    def proposal_names(self, crop_emb: Any) -> list[str] | None:
        """What the model would call each proposal: the prompt of its most probable bank class (the
        embedded model: "red mug", or a background / distractor prompt), or for an encoder without a
        bank the catalog's "{colour} {category}" prompt its crop is nearest. None when the features are
        not crop embeddings (a frame-level backend)."""
        if not isinstance(crop_emb, np.ndarray) or crop_emb.ndim != 2:
            return None
        if len(crop_emb) == 0:
            return []
        encoder = self.encoder
        if isinstance(encoder, ClassBankPosterior) and isinstance(encoder.bank, dict):
            classes = [c for c in encoder.bank.get("classes") or [] if isinstance(c, dict)]
            p = np.asarray(encoder.class_posterior(crop_emb), dtype=np.float64)
            if classes and p.shape[1] == len(classes):
                return [str(classes[int(i)].get("prompt", "")) for i in np.argmax(p, axis=1)]
        prompts = [text for text, _, _ in vocab.class_prompts()]
        text_emb = np.asarray(self.encoder.embed_texts(prompts), dtype=np.float64)
        cos = crop_emb.astype(np.float64) @ text_emb.T
        return [prompts[int(i)] for i in np.argmax(cos, axis=1)]

    def closest(
        self, phrase: str, all_scores: list[Detection], proposals: list[ObjectProposal], crop_emb: Any
    ) -> list[tuple[str, float]]:
        """(name, score) of the proposals nearest the query, best first (see the module doc); one
        entry per name, :data:`CLOSEST_NAMED` at most; [] when the model cannot name proposals."""
        names = self.proposal_names(crop_emb)
        if not names or len(names) != len(proposals):
            return []
        by_id = {p.proposal_id: n for p, n in zip(proposals, names, strict=True)}
        unique = list(dict.fromkeys(names))
        emb = np.asarray(self.encoder.embed_texts([phrase, *unique]), dtype=np.float64)
        emb /= np.maximum(np.linalg.norm(emb, axis=1, keepdims=True), 1e-12)
        text_sim = dict(zip(unique, (emb[1:] @ emb[0]).tolist(), strict=True))
        best: dict[str, float] = {}
        for d in all_scores:
            name = by_id.get(d.proposal.proposal_id)
            if name is not None and d.score > best.get(name, -1.0):
                best[name] = d.score
        ranked = sorted(best.items(), key=lambda kv: (round(kv[1], 2), text_sim[kv[0]]), reverse=True)
        return [(n, float(s)) for n, s in ranked[:CLOSEST_NAMED]]

    def prefetch_texts(self, parses: list[QueryParse]) -> None:
        """Embed every phrase the queries will need (targets, references, background) in one batch."""
        texts = list(self.background_prompts)
        for parse in parses:
            texts.append(parse.target_phrase)
            grounded = vocab.grounded_phrase(parse.target_phrase)
            if grounded is not None and not isinstance(self.encoder, CalibratedScorer):
                texts.append(grounded)
            for rel in parse.structured():
                if rel.reference:
                    try:
                        texts.append(parse_query(rel.reference).target_phrase)
                    except QueryError:
                        continue  # reported in the relation notes when the relation is resolved
        self.encoder.embed_texts(list(dict.fromkeys(texts)))

    # ------------------------------------------------------------------ entry points
    def detect(
        self,
        frame: RGBDFrame,
        query: str,
        *,
        proposal_config: ProposalConfig | None = None,
        regions: Mapping[str, Region] | None = None,
    ) -> DetectionResult:
        """Validate + parse the query, propose, embed, score; raises QueryError on a bad query and
        its subclass UnknownCategoryError on a query for a kind of object the model does not know.

        proposal_config / regions: this call's proposal settings (e.g. the work cell's fixtures
        masked out) and named regions, instead of the detector's own.
        """
        t_start = time.perf_counter()
        parse = parse_query(query)  # fail fast, before any compute
        unknown = self.unknown_category(parse)
        if unknown is not None:
            raise UnknownCategoryError(unknown, vocab.category_head(parse.target_phrase))
        prepared = self.prepare(frame, proposal_config)
        return self._result(frame, query, prepared, t_start, regions)

    def detect_many(
        self,
        frame: RGBDFrame,
        queries: list[str],
        *,
        proposal_config: ProposalConfig | None = None,
        regions: Mapping[str, Region] | None = None,
    ) -> list[DetectionResult]:
        """Several queries on one frame: proposals and crop embeddings computed once. A query for a
        kind of object the model does not know gets a result with no detection and the reason in its
        ``relation_notes`` (the other queries are answered as usual).

        With ``overlap_text`` the phrases are embedded on the detector's worker thread while the
        geometry runs (text does not depend on the image; torch and most numpy / open3d work release
        the GIL); a failure there is raised here.
        """
        t_start = time.perf_counter()
        parses = [parse_query(q) for q in queries]
        prefetch = self._submit_prefetch(parses) if self.overlap_text else None
        if prefetch is not None:
            try:
                prepared = self.prepare(frame, proposal_config)
            finally:
                wait_futures([prefetch])
            prefetch.result()
        else:
            prepared = self.prepare(frame, proposal_config)
            self.prefetch_texts(parses)
        return [self._result(frame, q, prepared, t_start, regions) for q in queries]
