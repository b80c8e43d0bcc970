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
``relation_pool`` (for an encoder with ``calibrated_scores`` every detection above threshold, since its
score already separates a blue cube from a red one). The relation's winner comes first; a relation no
candidate satisfies leaves no detection, and ``DetectionResult.relation_notes`` says why. The background softmax says "is this the query rather than the
table?"; it does not separate a blue cube from a red one for "red cube" (both beat "table"): rank order
and the relative likelihood do that.

Encoder hooks (both optional): an encoder with ``calibrated_scores(crop_emb, query) -> (N,)`` in [0, 1]
supplies its own calibrated score (e.g. against a bank of concrete alternatives, see
``perception.embedded``); it replaces the background softmax, while ``similarity`` stays the raw cosine.
An encoder with ``default_threshold`` supplies the threshold used when none is passed; an explicit
``threshold`` argument always wins (without either, 0.5).

Detector-style backends: an encoder with ``frame_features(rgb, proposals)`` and
``proposal_scores(frame_state, phrase) -> (scores, iou)`` (OWLv2, :mod:`perception.owl`) replaces the
crops: one image pass per frame, its own boxes matched to the proposals, its own sigmoid score.

Contrast normalisation (``clahe=True``): the RGB image is equalised (CLAHE on the L channel of Lab)
before crops are cut, for the low-light limits the seed lists; geometry and masks are unaffected.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping

import numpy as np
import numpy.typing as npt

from dataclasses import replace

import cv2

from .encoders import ProposalCrop, VisionLanguageEncoder, make_crops
from core.frames import RGBDFrame
from .proposals import ProposalConfig, ProposalSet, propose_objects
from .query import QueryError, parse_query
from .spatial import Region, resolve
from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse, Relation

GENERIC_PHRASES = frozenset({"object", "objects", "thing", "things", "item", "items", "one"})
"""Target phrases that name no kind: every proposal matches them."""

DEFAULT_BACKGROUND_PROMPTS: tuple[str, ...] = (
    "table",
    "background",
    "an empty table surface",
    "robot arm",
    "a tray",
)


def clahe_rgb(rgb: npt.NDArray[np.uint8], clip_limit: float = 2.0, tile: int = 8) -> npt.NDArray[np.uint8]:
    """Contrast-limited adaptive histogram equalisation of the lightness (Lab L) of an RGB image."""
    lab = cv2.cvtColor(np.ascontiguousarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2LAB)
    eq = cv2.createCLAHE(clipLimit=clip_limit, tileGridSize=(tile, tile))
    lab[..., 0] = eq.apply(lab[..., 0])
    return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)


def relation_pool(detections: list[Detection], pool: float, logit_scale: float, calibrated: bool) -> list[int]:
    """Indices of the detections that plausibly are the target (see the module doc)."""
    if not detections:
        return []
    if calibrated:
        return list(range(len(detections)))
    best = max(d.similarity for d in detections)
    return [i for i, d in enumerate(detections) if np.exp(logit_scale * (d.similarity - best)) >= pool]


def apply_relations(
    detections: list[Detection],
    relations: list[str] | list[Relation],
    camera_position: npt.NDArray[np.float64] | None = None,
    pool: float = 0.3,
    logit_scale: float = 10.0,
    cam_to_world: npt.NDArray[np.float64] | None = None,
) -> list[Detection]:
    """Re-rank score-sorted detections by superlative relations (compatibility helper).

    ``relations``: names ("leftmost", ...) or :class:`Relation` values; binary relations need the
    detector (they name a reference object) and are skipped here. With ``cam_to_world`` left/right
    are resolved in 3D; without it (the old signature) from the image column of the mask centroid,
    and near/far from ``camera_position``.
    """
    rels = [r if isinstance(r, Relation) else Relation(str(r)) for r in relations]
    rels = [r for r in rels if r.kind in ("leftmost", "rightmost", "nearest", "farthest", "largest", "smallest")]
    if not detections or not rels:
        return detections
    cand = relation_pool(detections, pool, logit_scale, calibrated=False)
    if cam_to_world is not None:
        res = resolve([detections[i].proposal for i in cand], rels, cam_to_world)
        if res.failed or not res.order:
            return detections
        winner = cand[res.order[0]]
    else:
        cam = np.zeros(3) if camera_position is None else np.asarray(camera_position, dtype=np.float64)

        def key(p: ObjectProposal) -> tuple[float, ...]:
            out = []
            for r in rels:
                if r.kind in ("leftmost", "rightmost"):
                    x = float(np.nonzero(p.mask)[1].mean()) if p.mask.any() else 0.5 * (p.box_xyxy[0] + p.box_xyxy[2])
                    out.append(x if r.kind == "leftmost" else -x)
                elif r.kind in ("nearest", "farthest"):
                    d = float(np.linalg.norm(p.center - cam))
                    out.append(d if r.kind == "nearest" else -d)
                else:
                    v = float(np.prod(p.extents))
                    out.append(-v if r.kind == "largest" else v)
            return tuple(out)

        ordered = sorted(cand, key=lambda i: key(detections[i].proposal))
        winner = ordered[min(rels[0].rank, len(ordered)) - 1]
    return [detections[winner]] + [d for i, d in enumerate(detections) if i != winner]


def count_passes(encoder: object) -> int | None:
    """The encoder's image forward-pass counter, if it keeps one."""
    n = getattr(encoder, "image_forward_calls", None)
    return int(n) if isinstance(n, int) else None


class Detector:
    """Proposals + encoder + calibrated scores for text queries over one RGB-D frame.

    clahe: equalise the image's contrast before encoding. overlap_text: in ``detect_many``, embed
    the queries' phrases on a second thread while proposals and crops are computed. regions: named world-frame regions
    ((lo, hi) corners) that "in the <name>" resolves against, e.g. ``{"tray": ((x0, y0, z0), (x1, y1, z1))}``.
    """

    def __init__(
        self,
        encoder: VisionLanguageEncoder,
        threshold: float | None = None,
        proposal_config: ProposalConfig = ProposalConfig(),
        background_prompts: tuple[str, ...] = DEFAULT_BACKGROUND_PROMPTS,
        crop_context: float = 0.15,
        relation_pool: float = 0.3,
        clahe: bool = False,
        regions: dict[str, Region] | None = None,
        overlap_text: bool = True,
    ) -> None:
        self.encoder = encoder
        self.overlap_text = bool(overlap_text)
        if threshold is None:
            threshold = getattr(encoder, "default_threshold", None)
        self.threshold = float(threshold) if threshold is not None else 0.5
        self.proposal_config = proposal_config
        self.background_prompts = tuple(background_prompts)
        self.crop_context = crop_context
        self.relation_pool = relation_pool
        self.clahe = bool(clahe)
        self.regions: dict[str, Region] = dict(regions or {})

    @property
    def backend(self) -> str:
        return str(getattr(self.encoder, "name", type(self.encoder).__name__))

    @property
    def calibrated(self) -> bool:
        return callable(getattr(self.encoder, "calibrated_scores", None)) or callable(
            getattr(self.encoder, "proposal_scores", None)
        )

    def _crop_size(self) -> int | None:
        size = getattr(self.encoder, "image_size", None)
        return int(size) if size else None

    def _encoder_frame(self, frame: RGBDFrame) -> RGBDFrame:
        """The frame the encoder sees (contrast-normalised when ``clahe``)."""
        return replace(frame, rgb=clahe_rgb(frame.rgb)) if self.clahe else frame

    def prepare(
        self, frame: RGBDFrame, proposal_config: ProposalConfig | None = None
    ) -> tuple[ProposalSet, list[ProposalCrop], np.ndarray, dict[str, float]]:
        """Proposals, crops and crop embeddings of a frame (shared by every query on it)."""
        t0 = time.perf_counter()
        pset = propose_objects(frame, proposal_config or self.proposal_config)
        t1 = time.perf_counter()
        before = count_passes(self.encoder)
        frame_hook = getattr(self.encoder, "frame_features", None)
        if callable(frame_hook):  # a detector-style backend (OWLv2): one image pass, boxes matched to proposals
            crops = []
            emb = frame_hook(self._encoder_frame(frame).rgb, pset.proposals)
        else:
            crops = make_crops(self._encoder_frame(frame), pset.proposals, context=self.crop_context, size=self._crop_size())
            emb = self.encoder.embed_crops(crops) if crops else np.zeros((0, 1), np.float32)
        after = count_passes(self.encoder)
        self._last_passes = (after - before) if (before is not None and after is not None) else int(bool(crops))
        t2 = time.perf_counter()
        return pset, crops, emb, {"proposals": (t1 - t0) * 1e3, "encode": (t2 - t1) * 1e3}

    def score(self, crop_emb: np.ndarray, parse: QueryParse) -> tuple[np.ndarray, np.ndarray]:
        """(calibrated scores, raw cosines) of every crop for the parsed query."""
        return self.score_phrase(crop_emb, parse.target_phrase)

    def score_phrase(self, crop_emb: np.ndarray, phrase: str) -> tuple[np.ndarray, np.ndarray]:
        """(calibrated scores, raw cosines) of every crop for one target phrase.

        A generic noun alone ("object", "thing", "item": what the parser leaves of "the leftmost
        one") names no kind of object: every proposal is one (geometry found it standing on the
        table), so every proposal scores 1 and the relations alone choose.
        """
        if phrase.strip().lower() in GENERIC_PHRASES:
            n = len(crop_emb)
            return np.ones(n), np.ones(n)
        words = phrase.strip().lower().split()
        if len(words) >= 2 and words[-1] in GENERIC_PHRASES and isinstance(crop_emb, np.ndarray):
            generic = self._generic_head_scores(crop_emb, words[:-1])
            if generic is not None:
                return generic, generic
        frame_scores = getattr(self.encoder, "proposal_scores", None)
        if callable(frame_scores) and not isinstance(crop_emb, np.ndarray):
            scores, _iou = frame_scores(crop_emb, phrase)  # OWL: box scores matched to proposals
            return np.asarray(scores, np.float64), np.asarray(scores, np.float64)
        texts = [phrase, *self.background_prompts]
        text_emb = self.encoder.embed_texts(texts)
        if len(crop_emb) == 0:
            return np.zeros(0), np.zeros(0)
        cos = crop_emb @ text_emb.T  # (N, 1 + B)
        calibrated = getattr(self.encoder, "calibrated_scores", None)
        if callable(calibrated):
            scores = np.asarray(calibrated(crop_emb, phrase), dtype=np.float64).reshape(-1)
            return scores, cos[:, 0].astype(np.float64)
        logits = float(getattr(self.encoder, "logit_scale", 10.0)) * cos
        logits -= logits.max(axis=1, keepdims=True)
        prob = np.exp(logits)
        prob /= prob.sum(axis=1, keepdims=True)
        return prob[:, 0].astype(np.float64), cos[:, 0].astype(np.float64)

    def _generic_head_scores(self, crop_emb: np.ndarray, modifiers: list[str]) -> np.ndarray | None:
        """"red object" with an encoder that scores against a class bank (the embedded model): the
        posterior mass of the object classes whose prompt contains every modifier word. None when the
        encoder has no bank (CLIP and the attribute encoder read "red object" directly)."""
        posterior = getattr(self.encoder, "class_posterior", None)
        bank = getattr(self.encoder, "bank", None)
        if not callable(posterior) or not isinstance(bank, dict) or len(crop_emb) == 0:
            return None
        classes = bank.get("classes") or []
        truth = np.array(
            [
                1.0 if c.get("kind") == "object" and all(m in str(c.get("prompt", "")).split() for m in modifiers) else 0.0
                for c in classes
            ]
        )
        if not truth.any():
            return None  # the modifiers name nothing the bank knows: let the encoder read the phrase
        p = np.asarray(posterior(crop_emb), dtype=np.float64)
        if p.shape[1] != len(truth):
            return None
        return np.clip(p @ truth, 0.0, 1.0)

    # ------------------------------------------------------------------ ranking + relations
    def rank(
        self,
        parse: QueryParse,
        proposals: list[ObjectProposal],
        scores: np.ndarray,
        sims: np.ndarray,
        cam_to_world: np.ndarray,
        reference: "Callable[[str], ObjectProposal | None] | None" = None,
        regions: Mapping[str, Region] | None = None,
    ) -> tuple[list[Detection], list[Detection], list[str]]:
        """(detections above threshold with relations applied, all scored proposals, relation notes)."""
        all_scores = [
            Detection(proposal=p, query=parse.text, score=float(s), similarity=float(c))
            for p, s, c in zip(proposals, scores, sims)
        ]
        all_scores.sort(key=lambda d: (d.score, d.similarity), reverse=True)
        kept = [d for d in all_scores if d.score >= self.threshold]
        relations = parse.structured()
        if not relations or not kept:
            notes = [f"{r.describe()}: no candidate above threshold" for r in relations] if relations else []
            return kept, all_scores, notes
        pool = relation_pool(kept, self.relation_pool, float(getattr(self.encoder, "logit_scale", 10.0)), self.calibrated)
        res = resolve([kept[i].proposal for i in pool], relations, cam_to_world, reference,
                      dict(self.regions if regions is None else regions))
        if res.failed:
            return [], all_scores, res.notes
        ordered = [pool[i] for i in res.order]
        rest = [i for i in range(len(kept)) if i not in ordered]
        return [kept[i] for i in ordered + rest], all_scores, res.notes

    def _reference_lookup(self, frame: RGBDFrame, proposals: list[ObjectProposal], crop_emb: np.ndarray, depth: int = 1,
                          regions: Mapping[str, Region] | None = None):
        """phrase -> the best proposal for it (its own relations applied), or None below threshold."""

        def lookup(phrase: str) -> ObjectProposal | None:
            try:
                parse = parse_query(phrase)
            except Exception:  # noqa: BLE001 - an unparsable reference just is not found
                return None
            scores, sims = self.score_phrase(crop_emb, parse.target_phrase)
            ref = self._reference_lookup(frame, proposals, crop_emb, depth - 1, regions) if depth > 0 else None
            kept, _, _ = self.rank(parse, proposals, scores, sims, frame.cam_to_world, ref, regions)
            return kept[0].proposal if kept else None

        return lookup

    def _result(
        self,
        frame: RGBDFrame,
        query: str,
        pset: ProposalSet,
        crop_emb: np.ndarray,
        timings: dict[str, float],
        t_start: float,
        regions: Mapping[str, Region] | None = None,
    ) -> DetectionResult:
        parse = parse_query(query)
        t0 = time.perf_counter()
        scores, sims = self.score(crop_emb, parse)
        text_ms = (time.perf_counter() - t0) * 1e3
        kept, all_scores, notes = self.rank(
            parse, pset.proposals, scores, sims, frame.cam_to_world,
            self._reference_lookup(frame, pset.proposals, crop_emb, regions=regions),
            regions,
        )
        t = dict(timings)
        t["encode"] = t.get("encode", 0.0) + text_ms
        t["text"] = text_ms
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
            encoder_passes=getattr(self, "_last_passes", 0),
        )

    def prefetch_texts(self, parses: list[QueryParse]) -> None:
        """Embed every phrase the queries will need (targets, references, background) in one batch."""
        texts = list(self.background_prompts)
        for parse in parses:
            texts.append(parse.target_phrase)
            for rel in parse.structured():
                if rel.reference:
                    try:
                        texts.append(parse_query(rel.reference).target_phrase)
                    except QueryError:
                        continue  # reported in the relation notes when the relation is resolved
        self.encoder.embed_texts(list(dict.fromkeys(texts)))

    def detect(
        self,
        frame: RGBDFrame,
        query: str,
        *,
        proposal_config: ProposalConfig | None = None,
        regions: Mapping[str, Region] | None = None,
    ) -> DetectionResult:
        """Validate + parse the query, propose, embed, score; raises QueryError on a bad query.

        proposal_config / regions: this call's proposal settings (e.g. the work cell's fixtures
        masked out) and named regions, instead of the detector's own.
        """
        t_start = time.perf_counter()
        parse_query(query)  # fail fast, before any compute
        pset, _crops, emb, timings = self.prepare(frame, proposal_config)
        return self._result(frame, query, pset, emb, timings, t_start, regions)

    def detect_many(
        self,
        frame: RGBDFrame,
        queries: list[str],
        *,
        proposal_config: ProposalConfig | None = None,
        regions: Mapping[str, Region] | None = None,
    ) -> list[DetectionResult]:
        """Several queries on one frame: proposals and crop embeddings computed once."""
        t_start = time.perf_counter()
        parses = [parse_query(q) for q in queries]
        if self.overlap_text:
            # Text does not depend on the image: embed the phrases on a second thread while the
            # geometry runs (torch and most numpy / open3d work release the GIL).
            import threading

            errors: list[BaseException] = []

            def _texts() -> None:
                try:
                    self.prefetch_texts(parses)
                except BaseException as exc:  # noqa: BLE001 - re-raised on the caller's thread
                    errors.append(exc)

            worker = threading.Thread(target=_texts, name="detector-text", daemon=True)
            worker.start()
            try:
                pset, _crops, emb, timings = self.prepare(frame, proposal_config)
            finally:
                worker.join()
            if errors:
                raise errors[0]
        else:
            pset, _crops, emb, timings = self.prepare(frame, proposal_config)
            self.prefetch_texts(parses)
        out = []
        for q in queries:
            out.append(self._result(frame, q, pset, emb, timings, t_start, regions))
        return out
