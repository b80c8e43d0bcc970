"""What every vision-language backend shares: the encoder protocol, its optional capabilities, crops.

A backend is a :class:`VisionLanguageEncoder`: text and proposal crops into one L2-normalised
embedding space. Everything else the :class:`~perception.detector.Detector` can use is optional and
spelled out as a small runtime-checkable protocol, so the detector asks ``isinstance(encoder,
CalibratedScorer)`` instead of probing attribute names:

- :class:`CalibratedScorer`: its own score in [0, 1] per crop and query (the embedded model's class
  bank), replacing the detector's softmax against background prompts;
- :class:`DefaultThreshold`: the threshold its scores were calibrated for;
- :class:`ClassBankPosterior`: p(class | crop) over a bank of named classes ("red object" reads it);
- :class:`FrameLevelDetector`: a detector-style backend (OWLv2) that scores the proposals from one
  pass over the whole frame instead of embedding crops;
- :class:`CountsForwardPasses`: an image forward-pass counter (results report passes per call);
- :class:`PreferredCropSize`: the square crop size its image tower takes;
- :class:`ScaledSimilarity`: the inverse temperature of its cosine similarities;
- :class:`Autocasting`: a switchable autocast dtype (the seed baseline runs fp32);
- :class:`CachesTextEmbeddings`: its per-string :class:`TextEmbeddingCache`.

Every backend caches text embeddings with one :class:`TextEmbeddingCache`. Nothing here imports
torch or transformers.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Generic, Protocol, TypeVar, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from core.frames import RGBDFrame

FloatArray = npt.NDArray[np.float32]

BACKGROUND_DIM = 0.3
"""Factor applied to crop pixels outside the proposal mask."""


class ModelLoadError(RuntimeError):
    """A model could not be loaded (missing directory, not a checkpoint of the expected kind, offline)."""


@dataclass
class ProposalCrop:
    """One proposal cut out of the frame for an image encoder.

    rgb: (h, w, 3) uint8 crop with context around the box, pixels outside the mask dimmed.
    mask: (h, w) bool, the proposal mask in crop coordinates. proposal: the source proposal.
    """

    rgb: npt.NDArray[np.uint8]
    mask: npt.NDArray[np.bool_]
    proposal: ObjectProposal


# ---------------------------------------------------------------------------------------------- protocols


@runtime_checkable
class VisionLanguageEncoder(Protocol):
    """Text and proposal crops into a shared space; rows L2-normalised float32."""

    name: str

    def embed_texts(self, texts: list[str]) -> FloatArray: ...

    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray: ...


@runtime_checkable
class CalibratedScorer(Protocol):
    """Scores crops against a query itself: (N,) in [0, 1], one threshold for every wording."""

    def calibrated_scores(self, crop_emb: FloatArray, query: str) -> npt.NDArray[np.float64]: ...


@runtime_checkable
class DefaultThreshold(Protocol):
    """The threshold the detector uses unless it is given one."""

    default_threshold: float


@runtime_checkable
class ClassBankPosterior(Protocol):
    """A bank of named classes (``bank["classes"]``: dicts with "prompt" and "kind") and each crop's
    posterior over it, (N, C)."""

    bank: dict[str, Any]

    def class_posterior(self, crop_emb: FloatArray) -> npt.NDArray[np.float64]: ...


@runtime_checkable
class FrameLevelDetector(Protocol):
    """A detector-style backend: one pass over the frame, its own boxes matched to the proposals.

    ``frame_features`` returns the backend's per-frame state (it replaces the crop embeddings);
    ``proposal_scores`` scores every proposal for one phrase from it: (scores, matched IoU).
    """

    def frame_features(self, rgb: npt.NDArray[np.uint8], proposals: list[ObjectProposal]) -> Any: ...

    def proposal_scores(
        self, frame: Any, phrase: str
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...


@runtime_checkable
class CountsForwardPasses(Protocol):
    """Counts its image-encoder forward passes (monotonic)."""

    image_forward_calls: int


@runtime_checkable
class PreferredCropSize(Protocol):
    """Crops are cut square at this size (pixels) for this encoder."""

    image_size: int


@runtime_checkable
class ScaledSimilarity(Protocol):
    """Inverse softmax temperature the detector uses to turn cosines into probabilities."""

    logit_scale: float


@runtime_checkable
class Autocasting(Protocol):
    """Runs its towers under ``autocast_dtype`` (None: fp32); callers may switch it per call."""

    autocast_dtype: Any


@runtime_checkable
class CachesTextEmbeddings(Protocol):
    """Keeps its text embeddings in one :class:`TextEmbeddingCache`."""

    text_cache: TextEmbeddingCache


# ------------------------------------------------------------------------------------------------ caches


class TextEmbeddingCache:
    """Per-string text embeddings: each new string is embedded once, in one batch per call.

    ``embed_batch(texts)`` returns (len(texts), dim) rows for distinct, not yet cached strings; it is
    called at most once per :meth:`embed` call and never with a string already cached. Thread-safe:
    concurrent callers (the detector's text prefetch beside the image pass) never embed a string twice.
    ``hits`` counts strings served from the cache, ``batches`` the calls to ``embed_batch``.
    """

    def __init__(self, embed_batch: Callable[[list[str]], FloatArray], dim: int) -> None:
        self._embed_batch = embed_batch
        self.dim = int(dim)
        self._rows: dict[str, FloatArray] = {}
        self._lock = threading.RLock()
        self.hits = 0
        self.batches = 0

    def __len__(self) -> int:
        return len(self._rows)

    def __contains__(self, text: object) -> bool:
        return text in self._rows

    def embed(self, texts: list[str]) -> FloatArray:
        """(len(texts), dim) float32 rows, in order; duplicates allowed."""
        texts = list(texts)
        with self._lock:
            missing = list(dict.fromkeys(t for t in texts if t not in self._rows))
            self.hits += sum(1 for t in texts if t in self._rows)
            if missing:
                rows = np.asarray(self._embed_batch(missing), dtype=np.float32)
                if rows.shape != (len(missing), self.dim):
                    raise ValueError(f"embed_batch returned {rows.shape} for {len(missing)} texts of dim {self.dim}")
                self.batches += 1
                for t, row in zip(missing, rows, strict=True):
                    self._rows[t] = row
            if not texts:
                return np.zeros((0, self.dim), dtype=np.float32)
            return np.stack([self._rows[t] for t in texts]).astype(np.float32)

    def clear(self) -> None:
        with self._lock:
            self._rows.clear()

    @contextmanager
    def set_aside(self) -> Iterator[None]:
        """Run with an empty cache, then put the cached strings back (what was embedded meanwhile is
        dropped): for callers that must pay for every text as if new (the seed baseline)."""
        with self._lock:
            saved, self._rows = self._rows, {}
        try:
            yield
        finally:
            with self._lock:
                self._rows = saved


K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class BoundedCache(Generic[K, V]):
    """A thread-safe least-recently-inserted cache holding at most ``max_entries`` values."""

    def __init__(self, max_entries: int) -> None:
        self.max_entries = int(max_entries)
        self._items: OrderedDict[K, V] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._items)

    def get(self, key: K) -> V | None:
        with self._lock:
            return self._items.get(key)

    def put(self, key: K, value: V) -> None:
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.max_entries:
                self._items.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._items.clear()


# ------------------------------------------------------------------------------------------------- crops


def l2_normalize(x: npt.ArrayLike) -> FloatArray:
    """Rows scaled to unit length (a 1-D input becomes one row), float32."""
    a = np.asarray(x, dtype=np.float32)
    if a.ndim == 1:
        a = a[None, :]
    n = np.linalg.norm(a, axis=1, keepdims=True)
    return (a / np.maximum(n, 1e-12)).astype(np.float32)


def make_crops(
    frame: RGBDFrame,
    proposals: list[ObjectProposal],
    context: float = 0.15,
    size: int | None = None,
    dim: float = BACKGROUND_DIM,
) -> list[ProposalCrop]:
    """One crop per proposal: its box grown by ``context`` x the longer side on each side.

    Pixels outside the mask are dimmed to ``dim`` of their value. With ``size``, the crop is padded to a
    square (dimmed zeros) around the box centre and resized to ``size`` x ``size``.
    """
    h, w = frame.rgb.shape[:2]
    crops: list[ProposalCrop] = []
    for p in proposals:
        x0, y0, x1, y1 = p.box_xyxy
        side = max(x1 - x0, y1 - y0, 1)
        pad = round(context * side)
        if size is not None:  # square window centred on the box
            half = (side + 2 * pad + 1) // 2
            cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
            wx0, wy0, wx1, wy1 = cx - half, cy - half, cx + half, cy + half
        else:
            wx0, wy0, wx1, wy1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
        ow, oh = wx1 - wx0, wy1 - wy0
        rgb = np.zeros((oh, ow, 3), dtype=np.uint8)
        mask = np.zeros((oh, ow), dtype=bool)
        sx0, sy0, sx1, sy1 = max(wx0, 0), max(wy0, 0), min(wx1, w), min(wy1, h)
        if sx1 > sx0 and sy1 > sy0:
            dst = (slice(sy0 - wy0, sy1 - wy0), slice(sx0 - wx0, sx1 - wx0))
            rgb[dst] = frame.rgb[sy0:sy1, sx0:sx1]
            mask[dst] = p.mask[sy0:sy1, sx0:sx1]
        dimmed = np.where(mask[..., None], rgb, (rgb.astype(np.float32) * dim).astype(np.uint8))
        if size is not None and (oh != size or ow != size):
            interp = cv2.INTER_AREA if max(oh, ow) > size else cv2.INTER_LINEAR
            dimmed = cv2.resize(dimmed, (size, size), interpolation=interp)
            mask = cv2.resize(mask.astype(np.uint8), (size, size), interpolation=cv2.INTER_NEAREST) > 0
        crops.append(ProposalCrop(rgb=np.ascontiguousarray(dimmed), mask=mask, proposal=p))
    return crops


def resize_square(rgb: npt.NDArray[Any], size: int) -> npt.NDArray[Any]:
    """An image resized to ``size`` x ``size`` (area when shrinking, linear when growing), or itself."""
    if rgb.shape[:2] == (size, size):
        return rgb
    interp = cv2.INTER_AREA if max(rgb.shape[:2]) > size else cv2.INTER_LINEAR
    return cv2.resize(rgb, (size, size), interpolation=interp)
