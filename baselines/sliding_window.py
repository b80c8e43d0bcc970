"""The seed's sliding-window CLIP detector, kept as the measured baseline (``--detector sliding-window``).

Method, as the seed document writes it (``OpenVocabularyDetector.detect``): square windows of 224 and
336 px slide over the RGB image with a stride of 112 px (``range(0, H - h + 1, stride)`` in each
axis, so a 640x480 frame gives 12 + 6 = 18 windows); every window is embedded by the image tower and
compared with every query's text embedding; windows whose score clears the threshold become
detections with the window as their box; greedy non-maximum suppression (IoU 0.5) runs per label
(query). No depth, no masks: a detection's "mask" is its window rectangle, which is why its boxes are
window-sized, not object-sized.

Modes. ``mode="seed"``: one window per encoder forward pass, in fp32 (any autocast the encoder was
built with is switched off for the call), and the text queries encoded afresh on every call in one
batch (the encoder's text cache is set aside for the call), as the seed runs it. ``mode="batched"``: all windows of the
frame in batches of ``batch_size`` (the encoder's autocast, if any, stays on). Both give the same
windows and, up to floating point, the same scores.

Scores. ``score="calibrated"`` (default): the same calibrated score the proposal
:class:`~perception.detector.Detector` uses (the encoder's ``calibrated_scores`` when it has one,
otherwise a softmax against the background prompts), so one threshold means the same for both
detectors and they are compared on the same encoder and the same rule. ``score="cosine"``: the seed's
raw cosine similarity with its default threshold 0.25 (meaningful only for a real CLIP checkpoint).

Any :class:`~perception.models.base.VisionLanguageEncoder` works. Each window is handed to the encoder as
a :class:`~perception.models.base.ProposalCrop` whose mask is all true (nothing is dimmed: the seed sees
the whole window) and whose pseudo-proposal carries the window's geometry from its valid depth
pixels: the world points of the window, their median as centre and their 5th-95th percentile spans
along the world axes as extents (an axis-aligned box). The embedded model, which takes the mask as a
4th channel and the 3D extents as input, therefore sees the window the way the seed would (no
segmentation) plus the coarse size of whatever the window covers; spatial relations resolve against
the same pseudo-geometry.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator
from types import TracebackType
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.detection import Detection, DetectionResult, ObjectProposal, QueryParse
from core.frames import RGBDFrame
from core.pointcloud import depth_to_points
from perception.detector import DEFAULT_BACKGROUND_PROMPTS, Detector, clahe_rgb, forward_passes
from perception.models.base import (
    Autocasting,
    CachesTextEmbeddings,
    PreferredCropSize,
    ProposalCrop,
    VisionLanguageEncoder,
    resize_square,
)
from perception.query import QueryError, parse_query
from perception.spatial import Region

SEED_WINDOW_SIZES: tuple[tuple[int, int], ...] = ((224, 224), (336, 336))
SEED_STRIDE = 112
SEED_NMS_IOU = 0.5
SEED_COSINE_THRESHOLD = 0.25

WindowMode = Literal["seed", "batched"]
"""One fp32 window per encoder pass as the seed runs it, or all windows in batches."""
WindowScore = Literal["calibrated", "cosine"]
"""The proposal detector's calibrated score, or the seed's raw cosine."""


def window_boxes(
    height: int, width: int, window_sizes: tuple[tuple[int, int], ...] = SEED_WINDOW_SIZES, stride: int = SEED_STRIDE
) -> list[tuple[int, int, int, int]]:
    """The seed's windows as (x, y, w, h), in its loop order (size, then rows, then columns)."""
    boxes = []
    for win_h, win_w in window_sizes:
        for y in range(0, height - win_h + 1, stride):
            for x in range(0, width - win_w + 1, stride):
                boxes.append((x, y, win_w, win_h))
    return boxes


def box_iou_xywh(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """The seed's ``_iou`` on (x, y, w, h) boxes."""
    x1, y1, w1, h1 = a
    x2, y2, w2, h2 = b
    xi1, yi1 = max(x1, x2), max(y1, y2)
    xi2, yi2 = min(x1 + w1, x2 + w2), min(y1 + h1, y2 + h2)
    if xi2 <= xi1 or yi2 <= yi1:
        return 0.0
    inter = (xi2 - xi1) * (yi2 - yi1)
    union = w1 * h1 + w2 * h2 - inter
    return inter / union if union > 0 else 0.0


def nms_per_label(
    items: list[tuple[str, float, tuple[int, int, int, int], int]], iou_threshold: float = SEED_NMS_IOU
) -> list[tuple[str, float, tuple[int, int, int, int], int]]:
    """The seed's ``_nms``: (label, confidence, box_xywh, payload) items, greedy per label, best first."""
    groups: dict[str, list[tuple[str, float, tuple[int, int, int, int], int]]] = {}
    for it in items:
        groups.setdefault(it[0], []).append(it)
    out = []
    for group in groups.values():
        group = sorted(group, key=lambda it: it[1], reverse=True)
        while group:
            best = group.pop(0)
            out.append(best)
            group = [it for it in group if box_iou_xywh(best[2], it[2]) < iou_threshold]
    return out


@contextlib.contextmanager
def fp32(encoder: object) -> Iterator[None]:
    """Switch an encoder's autocast off for the duration (the seed runs fp32)."""
    if isinstance(encoder, Autocasting):
        saved = encoder.autocast_dtype
        encoder.autocast_dtype = None
        try:
            yield
        finally:
            encoder.autocast_dtype = saved
    else:
        yield


@contextlib.contextmanager
def fresh_text_cache(encoder: object) -> Iterator[None]:
    """Run with an empty text-embedding cache (the seed encodes its queries on every call), then put
    the encoder's own cache back untouched."""
    if isinstance(encoder, CachesTextEmbeddings):
        with encoder.text_cache.set_aside():
            yield
    else:
        yield


def window_proposal(
    index: int,
    box_xywh: tuple[int, int, int, int],
    shape: tuple[int, int],
    pts_img: npt.NDArray[np.float64],
    valid: npt.NDArray[np.bool_],
    rgb: npt.NDArray[np.uint8],
    max_points: int = 4000,
) -> ObjectProposal:
    """A window as an :class:`ObjectProposal`: rectangle mask, its valid depth points, axis-aligned box."""
    x, y, w, h = box_xywh
    mask = np.zeros(shape, dtype=bool)
    mask[y : y + h, x : x + w] = True
    # Every ``step``-th pixel in each axis: the seed needs no geometry at all, so the adapter keeps
    # its cost small (at most ``max_points`` points per window) instead of taking percentiles over all.
    step = max(1, int(np.sqrt(w * h / max_points)))
    win = (slice(y, y + h, step), slice(x, x + w, step))
    sub_valid = valid[win]
    pts = pts_img[win][sub_valid]
    cols = rgb[win][sub_valid]
    if len(pts):
        lo, hi = np.percentile(pts, 5, axis=0), np.percentile(pts, 95, axis=0)
        center = np.median(pts, axis=0)
        extents = np.maximum(hi - lo, 1e-3)
    else:
        center = np.zeros(3)
        extents = np.full(3, 0.05)
    return ObjectProposal(
        proposal_id=index,
        mask=mask,
        box_xyxy=(x, y, x + w, y + h),
        points=np.asarray(pts, dtype=np.float64),
        colors=np.asarray(cols, dtype=np.uint8),
        center=np.asarray(center, dtype=np.float64),
        extents=np.asarray(extents, dtype=np.float64),
        rotation=np.eye(3),
    )


class SlidingWindowDetector:
    """The seed's multi-scale sliding-window detector behind the :class:`Detector` interface.

    ``detect`` / ``detect_many`` return :class:`DetectionResult` like the proposal detector: the
    windows that survive NMS above threshold, best first (relations from the parse applied to the
    windows' pseudo-geometry), ``proposals`` = every window, ``encoder_passes`` = image forwards.
    """

    def __init__(
        self,
        encoder: VisionLanguageEncoder,
        threshold: float | None = None,
        mode: WindowMode = "seed",
        window_sizes: tuple[tuple[int, int], ...] = SEED_WINDOW_SIZES,
        stride: int = SEED_STRIDE,
        nms_iou: float = SEED_NMS_IOU,
        batch_size: int = 32,
        score: WindowScore = "calibrated",
        background_prompts: tuple[str, ...] = DEFAULT_BACKGROUND_PROMPTS,
        clahe: bool = False,
        regions: dict[str, Region] | None = None,
        max_scene_points: int = 60_000,
    ) -> None:
        if mode not in get_args(WindowMode):
            raise ValueError(f"mode must be 'seed' or 'batched', got {mode!r}")
        if score not in get_args(WindowScore):
            raise ValueError(f"score must be 'calibrated' or 'cosine', got {score!r}")
        self.encoder = encoder
        self.mode = mode
        self.window_sizes = tuple((int(h), int(w)) for h, w in window_sizes)
        self.stride = int(stride)
        self.nms_iou = float(nms_iou)
        self.batch_size = int(batch_size)
        self.score_mode = score
        self.clahe = bool(clahe)
        self.max_scene_points = int(max_scene_points)
        # The proposal detector supplies the calibrated scoring and relation pooling (same encoder).
        self._scorer = Detector(encoder, threshold=threshold, background_prompts=background_prompts, regions=regions)
        if threshold is None and score == "cosine":
            self._scorer.threshold = SEED_COSINE_THRESHOLD
        self.encoder_passes = 0

    def close(self) -> None:
        self._scorer.close()

    def __enter__(self) -> SlidingWindowDetector:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def threshold(self) -> float:
        return self._scorer.threshold

    @threshold.setter
    def threshold(self, value: float) -> None:
        self._scorer.threshold = float(value)

    @property
    def regions(self) -> dict[str, Region]:
        return self._scorer.regions

    @property
    def backend(self) -> str:
        return f"sliding-window[{self.mode}]:{self._scorer.backend}"

    def _crop(self, rgb: npt.NDArray[np.uint8], prop: ObjectProposal) -> ProposalCrop:
        x0, y0, x1, y1 = prop.box_xyxy
        win = rgb[y0:y1, x0:x1]
        if isinstance(self.encoder, PreferredCropSize) and self.encoder.image_size:
            win = resize_square(win, int(self.encoder.image_size))
        return ProposalCrop(rgb=np.ascontiguousarray(win), mask=np.ones(win.shape[:2], dtype=bool), proposal=prop)

    def prepare(
        self, frame: RGBDFrame
    ) -> tuple[
        list[ObjectProposal],
        np.ndarray,
        dict[str, float],
        int,
        tuple[npt.NDArray[np.float64], npt.NDArray[np.uint8], npt.NDArray[np.int32]],
    ]:
        """Windows (as pseudo-proposals), their embeddings, timings, encoder passes, scene cloud."""
        t0 = time.perf_counter()
        h, w = frame.rgb.shape[:2]
        pts_img, valid = depth_to_points(frame)
        rgb = clahe_rgb(frame.rgb) if self.clahe else np.asarray(frame.rgb, dtype=np.uint8)
        boxes = window_boxes(h, w, self.window_sizes, self.stride)
        props = [window_proposal(i, b, (h, w), pts_img, valid, frame.rgb) for i, b in enumerate(boxes)]
        crops = [self._crop(rgb, p) for p in props]
        t1 = time.perf_counter()
        before = forward_passes(self.encoder)
        calls = 0
        parts: list[np.ndarray] = []
        if self.mode == "seed":
            with fp32(self.encoder):
                for c in crops:  # one window per forward pass, as the seed does
                    parts.append(self.encoder.embed_crops([c]))
                    calls += 1
        else:
            for i in range(0, len(crops), self.batch_size):
                parts.append(self.encoder.embed_crops(crops[i : i + self.batch_size]))
                calls += 1
        emb = np.concatenate(parts) if parts else np.zeros((0, 1), np.float32)
        after = forward_passes(self.encoder)
        passes = (after - before) if (before is not None and after is not None) else calls
        t2 = time.perf_counter()
        flat = valid.ravel()
        scene_pts = pts_img.reshape(-1, 3)[flat]
        scene_cols = np.asarray(frame.rgb, dtype=np.uint8).reshape(-1, 3)[flat]
        if len(scene_pts) > self.max_scene_points:
            sel = np.linspace(0, len(scene_pts) - 1, self.max_scene_points).astype(np.int64)
            scene_pts, scene_cols = scene_pts[sel], scene_cols[sel]
        scene = (scene_pts, scene_cols, np.full(len(scene_pts), -1, np.int32))
        return props, emb, {"windows": (t1 - t0) * 1e3, "encode": (t2 - t1) * 1e3}, passes, scene

    def _scores(self, emb: np.ndarray, phrase: str) -> tuple[np.ndarray, np.ndarray]:
        if self.score_mode == "cosine":
            if len(emb) == 0:
                return np.zeros(0), np.zeros(0)
            cos = (emb @ self.encoder.embed_texts([phrase]).T)[:, 0].astype(np.float64)
            return cos, cos
        return self._scorer.score_phrase(emb, phrase)

    def _ranked(
        self, props: list[ObjectProposal], emb: np.ndarray, text: str, cam_to_world: np.ndarray, depth: int = 1
    ) -> tuple[QueryParse, list[Detection], list[Detection], list[str]]:
        """(parse, NMS survivors above threshold with relations applied, all windows scored, notes)."""
        parse = parse_query(text)
        scores, sims = self._scores(emb, parse.target_phrase)
        all_scores = [
            Detection(proposal=p, query=parse.text, score=float(s), similarity=float(c))
            for p, s, c in zip(props, scores, sims, strict=True)
        ]
        above = [
            (parse.text, d.score, (d.proposal.box_xyxy[0], d.proposal.box_xyxy[1],
                                   d.proposal.box_xyxy[2] - d.proposal.box_xyxy[0],
                                   d.proposal.box_xyxy[3] - d.proposal.box_xyxy[1]), i)
            for i, d in enumerate(all_scores)
            if d.score > self.threshold
        ]
        kept = [all_scores[it[3]] for it in nms_per_label(above, self.nms_iou)]
        kept.sort(key=lambda d: (d.score, d.similarity), reverse=True)
        all_scores.sort(key=lambda d: (d.score, d.similarity), reverse=True)
        relations = parse.structured()
        if not relations or not kept:
            return parse, kept, all_scores, ([f"{r.describe()}: no window above threshold" for r in relations] if relations else [])

        def reference(phrase: str) -> ObjectProposal | None:
            if depth <= 0:
                return None
            try:
                _, ref_kept, _, _ = self._ranked(props, emb, phrase, cam_to_world, depth - 1)
            except QueryError:  # an unparsable reference just is not found
                return None
            return ref_kept[0].proposal if ref_kept else None

        calibrated = self._scorer.calibrated and self.score_mode == "calibrated"
        ordered, notes = self._scorer.resolve_relations(kept, relations, cam_to_world, reference, calibrated=calibrated)
        return parse, ordered, all_scores, notes

    def detect(self, frame: RGBDFrame, query: str) -> DetectionResult:
        return self.detect_many(frame, [query])[0]

    def detect_many(self, frame: RGBDFrame, queries: list[str]) -> list[DetectionResult]:
        """All queries on one frame: the windows are embedded once, texts per query (cached)."""
        parses = [parse_query(q) for q in queries]  # fail fast, before any compute
        with fresh_text_cache(self.encoder) if self.mode == "seed" else contextlib.nullcontext():
            return self._detect_many(frame, queries, parses)

    def _detect_many(self, frame: RGBDFrame, queries: list[str], parses: list[QueryParse]) -> list[DetectionResult]:
        t_start = time.perf_counter()
        props, emb, timings, passes, scene = self.prepare(frame)
        self.encoder_passes += passes
        with fp32(self.encoder) if self.mode == "seed" else contextlib.nullcontext():
            self._scorer.prefetch_texts(parses)  # the seed encodes all its text queries in one batch
        out = []
        for q in queries:
            t0 = time.perf_counter()
            parse, kept, all_scores, notes = self._ranked(props, emb, q, frame.cam_to_world)
            t = dict(timings)
            t["text"] = (time.perf_counter() - t0) * 1e3
            t["total"] = (time.perf_counter() - t_start) * 1e3
            out.append(
                DetectionResult(
                    parse=parse,
                    detections=kept,
                    proposals=props,
                    scene_points=scene[0],
                    scene_colors=scene[1],
                    scene_segment=scene[2],
                    threshold=self.threshold,
                    backend=self.backend,
                    timings_ms=t,
                    all_scores=all_scores,
                    relation_notes=notes,
                    encoder_passes=passes,
                )
            )
        return out
