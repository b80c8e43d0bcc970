"""Open-vocabulary detection: geometric proposals named by a vision-language encoder.

Scoring. For each proposal i with crop embedding v_i and the target phrase embedding t (both unit):

    similarity_i = cos(v_i, t)
    score_i      = softmax_j(s * cos(v_i, p_j))[query],   p = [t, background prompts...]

i.e. P(query | crop) against the background alternatives ("table", "background", ...), with the
encoder's ``logit_scale`` s as inverse temperature. The score lies in [0, 1] and means the same for every
query; ``threshold`` applies to it. Relations from the parse (leftmost/rightmost by image x of the mask
centroid, nearest/farthest by distance from the camera, largest/smallest by 3D box volume) re-rank the
detections above threshold: among those whose likelihood relative to the best match,
exp(s * (similarity - best similarity)), is at least ``relation_pool``, the relation's winner comes
first; the rest keep score order. The background softmax says "is this the query rather than the
table?"; it does not separate a blue cube from a red one for "red cube" (both beat "table"): rank order
and the relative likelihood do that.

Encoder hooks (both optional): an encoder with ``calibrated_scores(crop_emb, query) -> (N,)`` in [0, 1]
supplies its own calibrated score (e.g. against a bank of concrete alternatives, see
``perception.embedded``); it replaces the background softmax, while ``similarity`` stays the raw cosine.
An encoder with ``default_threshold`` supplies the threshold used when none is passed; an explicit
``threshold`` argument always wins (without either, 0.5).
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

from .encoders import ProposalCrop, VisionLanguageEncoder, make_crops
from .frames import RGBDFrame
from .proposals import ProposalConfig, ProposalSet, propose_objects
from .query import parse_query
from .types import Detection, DetectionResult, ObjectProposal, QueryParse

DEFAULT_BACKGROUND_PROMPTS: tuple[str, ...] = (
    "table",
    "background",
    "an empty table surface",
    "robot arm",
    "a tray",
)


def _relation_key(relation: str, p: ObjectProposal, camera: npt.NDArray[np.float64]) -> float | None:
    """Sort key (smaller = better) for one relation, None if the relation is unknown."""
    if relation in ("leftmost", "rightmost"):
        x = float(np.nonzero(p.mask)[1].mean()) if p.mask.any() else 0.5 * (p.box_xyxy[0] + p.box_xyxy[2])
        return x if relation == "leftmost" else -x
    if relation in ("nearest", "farthest"):
        d = float(np.linalg.norm(p.center - camera))
        return d if relation == "nearest" else -d
    if relation in ("largest", "smallest"):
        v = float(np.prod(p.extents))
        return -v if relation == "largest" else v
    return None


def apply_relations(
    detections: list[Detection],
    relations: list[str],
    camera_position: npt.NDArray[np.float64],
    pool: float = 0.3,
    logit_scale: float = 10.0,
) -> list[Detection]:
    """Re-rank score-sorted detections by the parse's relations.

    The relation picks among the detections that plausibly are the target: those whose likelihood
    relative to the best match, exp(logit_scale * (similarity - best similarity)), is at least ``pool``
    (so "the rightmost red cube" chooses between the red cubes, not a blue cube that merely passed the
    background threshold). Its winner moves first (later relations break ties); the rest keep order.
    """
    if not detections or not relations:
        return detections
    best = max(d.similarity for d in detections)
    candidates = [
        i for i, d in enumerate(detections) if np.exp(logit_scale * (d.similarity - best)) >= pool
    ]
    keys = {}
    for i in candidates:
        k = [_relation_key(r, detections[i].proposal, camera_position) for r in relations]
        keys[i] = tuple(x for x in k if x is not None)
    if not any(keys.values()):
        return detections
    winner = min(candidates, key=lambda i: keys[i])
    return [detections[winner]] + [d for i, d in enumerate(detections) if i != winner]


class Detector:
    """Proposals + encoder + calibrated scores for text queries over one RGB-D frame."""

    def __init__(
        self,
        encoder: VisionLanguageEncoder,
        threshold: float | None = None,
        proposal_config: ProposalConfig = ProposalConfig(),
        background_prompts: tuple[str, ...] = DEFAULT_BACKGROUND_PROMPTS,
        crop_context: float = 0.15,
        relation_pool: float = 0.3,
    ) -> None:
        self.encoder = encoder
        if threshold is None:
            threshold = getattr(encoder, "default_threshold", None)
        self.threshold = float(threshold) if threshold is not None else 0.5
        self.proposal_config = proposal_config
        self.background_prompts = tuple(background_prompts)
        self.crop_context = crop_context
        self.relation_pool = relation_pool

    @property
    def backend(self) -> str:
        return str(getattr(self.encoder, "name", type(self.encoder).__name__))

    def _crop_size(self) -> int | None:
        size = getattr(self.encoder, "image_size", None)
        return int(size) if size else None

    def prepare(self, frame: RGBDFrame) -> tuple[ProposalSet, list[ProposalCrop], np.ndarray, dict[str, float]]:
        """Proposals, crops and crop embeddings of a frame (shared by every query on it)."""
        t0 = time.perf_counter()
        pset = propose_objects(frame, self.proposal_config)
        t1 = time.perf_counter()
        crops = make_crops(frame, pset.proposals, context=self.crop_context, size=self._crop_size())
        emb = self.encoder.embed_crops(crops) if crops else np.zeros((0, 1), np.float32)
        t2 = time.perf_counter()
        return pset, crops, emb, {"proposals": (t1 - t0) * 1e3, "encode": (t2 - t1) * 1e3}

    def score(self, crop_emb: np.ndarray, parse: QueryParse) -> tuple[np.ndarray, np.ndarray]:
        """(calibrated scores, raw cosines) of every crop for the parsed query."""
        texts = [parse.target_phrase, *self.background_prompts]
        text_emb = self.encoder.embed_texts(texts)
        if len(crop_emb) == 0:
            return np.zeros(0), np.zeros(0)
        cos = crop_emb @ text_emb.T  # (N, 1 + B)
        calibrated = getattr(self.encoder, "calibrated_scores", None)
        if callable(calibrated):
            scores = np.asarray(calibrated(crop_emb, parse.target_phrase), dtype=np.float64).reshape(-1)
            return scores, cos[:, 0].astype(np.float64)
        logits = float(getattr(self.encoder, "logit_scale", 10.0)) * cos
        logits -= logits.max(axis=1, keepdims=True)
        prob = np.exp(logits)
        prob /= prob.sum(axis=1, keepdims=True)
        return prob[:, 0].astype(np.float64), cos[:, 0].astype(np.float64)

    def _result(
        self,
        frame: RGBDFrame,
        query: str,
        pset: ProposalSet,
        crop_emb: np.ndarray,
        timings: dict[str, float],
        t_start: float,
    ) -> DetectionResult:
        parse = parse_query(query)
        t0 = time.perf_counter()
        scores, sims = self.score(crop_emb, parse)
        text_ms = (time.perf_counter() - t0) * 1e3
        all_scores = [
            Detection(proposal=p, query=parse.text, score=float(s), similarity=float(c))
            for p, s, c in zip(pset.proposals, scores, sims)
        ]
        all_scores.sort(key=lambda d: (d.score, d.similarity), reverse=True)
        kept = [d for d in all_scores if d.score >= self.threshold]
        kept = apply_relations(
            kept,
            parse.relations,
            frame.camera_position,
            self.relation_pool,
            float(getattr(self.encoder, "logit_scale", 10.0)),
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
        )

    def detect(self, frame: RGBDFrame, query: str) -> DetectionResult:
        """Validate + parse the query, propose, embed, score; raises QueryError on a bad query."""
        t_start = time.perf_counter()
        parse_query(query)  # fail fast, before any compute
        pset, _crops, emb, timings = self.prepare(frame)
        return self._result(frame, query, pset, emb, timings, t_start)

    def detect_many(self, frame: RGBDFrame, queries: list[str]) -> list[DetectionResult]:
        """Several queries on one frame: proposals and crop embeddings computed once."""
        t_start = time.perf_counter()
        for q in queries:
            parse_query(q)
        pset, _crops, emb, timings = self.prepare(frame)
        out = []
        for q in queries:
            out.append(self._result(frame, q, pset, emb, timings, t_start))
        return out
