"""OWLv2 backend (``transformers`` ``Owlv2ForObjectDetection``): its own boxes, matched to the proposals.

OWLv2 is a detector, not a crop classifier: one forward of the whole image gives, for every patch, a
box and a class embedding; a text query scores every box. :class:`OwlEncoder` runs that forward once
per frame (:meth:`OwlEncoder.frame_features`), caches text embeddings per string, and
:meth:`OwlEncoder.proposal_scores` scores the *proposals*: each proposal takes the best sigmoid score
of the OWL boxes that overlap its 2D box with IoU >= ``match_iou`` (0 when none does), so masks, clouds
and 3D boxes still come from geometry while the naming comes from OWL's own localisation.
:class:`~perception.detector.Detector` recognises it as a
:class:`~perception.models.base.FrameLevelDetector` and calls it instead of cutting crops; the sliding-window baseline can use it too (``embed_crops`` embeds crops
with OWLv2's CLIP image tower, pooled and projected).

Preprocessing follows ``Owlv2ImageProcessor``: the RGB image is padded to a square at the bottom and
right (grey 0.5), resized to the model's image size and normalised with the checkpoint's mean/std;
boxes come back as (cx, cy, w, h) in [0, 1] of the padded square.

``OwlEncoder(id_or_dir)`` loads any checkpoint (``google/owlv2-base-patch16-ensemble`` where the hub
is reachable, or a local directory); tests use a tiny random config written by
``tests.support.models.build_tiny_owl``. The score is OWL's per-query sigmoid, calibrated by OWL's
own training (the ``default_threshold`` 0.1 is the value OWL-ViT's examples use).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from perception.models.base import FloatArray, ProposalCrop, TextEmbeddingCache, l2_normalize, resize_square
from perception.models.checkpoint import load_checkpoint, load_image_normalisation, pooled


@dataclass
class OwlFrame:
    """One frame's OWLv2 image pass: patch features, their boxes (pixels, xyxy) and objectness."""

    image_feats: Any  # torch (1, P, D)
    boxes_xyxy: npt.NDArray[np.float64]  # (P, 4) in image pixels
    objectness: npt.NDArray[np.float64]  # (P,) sigmoid
    proposal_boxes: npt.NDArray[np.float64]  # (N, 4) the proposals' boxes, pixels xyxy

    def __len__(self) -> int:
        return len(self.proposal_boxes)


def box_iou_matrix(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(N, M) IoU of xyxy boxes."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, 1e-9)


class OwlEncoder:
    """OWLv2 through transformers, with the frame-level hook the Detector uses.

    Counters for tests and benchmarks: ``image_forward_calls``, ``text_forward_calls``, ``text_cache_hits``.
    """

    logit_scale = 10.0
    default_threshold = 0.1

    def __init__(
        self,
        model_id_or_dir: str,
        device: str = "cpu",
        autocast_dtype: Any = None,
        local_files_only: bool = False,
        match_iou: float = 0.5,
    ) -> None:
        import torch
        from transformers import Owlv2ForObjectDetection

        model, tokenizer, source, path = load_checkpoint(Owlv2ForObjectDetection, "OWLv2", model_id_or_dir, local_files_only)
        self.torch = torch
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer
        self.autocast_dtype = autocast_dtype
        self.match_iou = float(match_iou)
        self.name = f"owlv2:{path.name if path.exists() else source}"
        self.image_size = int(model.config.vision_config.image_size)
        self.max_text_len = int(getattr(model.config.text_config, "max_position_embeddings", 16))
        mean, std = load_image_normalisation(source, local_files_only)
        self.mean = np.asarray(mean, dtype=np.float32)
        self.std = np.asarray(std, dtype=np.float32)
        self.text_cache = TextEmbeddingCache(self._embed_text_batch, self.embedding_dim)
        self.image_forward_calls = 0

    @property
    def text_forward_calls(self) -> int:
        return self.text_cache.batches

    @property
    def text_cache_hits(self) -> int:
        return self.text_cache.hits

    @property
    def embedding_dim(self) -> int:
        cfg = self.model.config
        return int(cfg.projection_dim if hasattr(cfg, "projection_dim") else cfg.text_config.hidden_size)

    def _autocast(self) -> Any:
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return self.torch.autocast(device_type=self.device.type, dtype=self.autocast_dtype)

    def _pixels(self, images: list[npt.NDArray[np.uint8]], pad_square: bool) -> Any:
        s = self.image_size
        out = []
        for rgb in images:
            img = np.asarray(rgb, dtype=np.float32) / 255.0
            if pad_square:
                h, w = img.shape[:2]
                side = max(h, w)
                padded = np.full((side, side, 3), 0.5, dtype=np.float32)
                padded[:h, :w] = img
                img = padded
            img = resize_square(img, s)
            out.append((img - self.mean) / self.std)
        arr = np.stack(out).transpose(0, 3, 1, 2)
        return self.torch.from_numpy(np.ascontiguousarray(arr)).to(self.device)

    # ---------------------------------------------------------------- text
    def embed_texts(self, texts: list[str]) -> FloatArray:
        """Projected, L2-normalised text embeddings (the OWL query embeddings); cached per string."""
        return self.text_cache.embed(texts)

    def _embed_text_batch(self, texts: list[str]) -> FloatArray:
        tok = self.tokenizer(texts, padding="max_length", truncation=True, max_length=self.max_text_len, return_tensors="pt")
        tok = {k: v.to(self.device) for k, v in tok.items() if k in ("input_ids", "attention_mask")}
        with self.torch.inference_mode(), self._autocast():
            feats = pooled(self.model.owlv2.get_text_features(**tok))
        return l2_normalize(feats.float().cpu().numpy())

    # ---------------------------------------------------------------- crops (sliding window)
    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray:
        """Crops through OWLv2's CLIP image tower (pooled, projected, unit rows): one forward per call."""
        if not crops:
            return np.zeros((0, self.embedding_dim), dtype=np.float32)
        pixels = self._pixels([c.rgb for c in crops], pad_square=False)
        with self.torch.inference_mode(), self._autocast():
            feats = pooled(self.model.owlv2.get_image_features(pixel_values=pixels))
        self.image_forward_calls += 1
        return l2_normalize(feats.float().cpu().numpy())

    # ---------------------------------------------------------------- frame-level hook
    def frame_features(self, rgb: npt.NDArray[np.uint8], proposals: list[ObjectProposal]) -> OwlFrame:
        """One OWLv2 image forward: patch features and boxes (pixels) for the whole frame."""
        h, w = rgb.shape[:2]
        side = float(max(h, w))
        pixels = self._pixels([rgb], pad_square=True)
        torch = self.torch
        with torch.inference_mode(), self._autocast():
            feature_map, _ = self.model.image_embedder(pixel_values=pixels)
            b, ph, pw, d = feature_map.shape
            image_feats = feature_map.reshape(b, ph * pw, d)
            boxes = self.model.box_predictor(image_feats, feature_map)
            objectness = self.model.objectness_predictor(image_feats)
        self.image_forward_calls += 1
        cxcywh = boxes[0].float().cpu().numpy().astype(np.float64)
        xyxy = np.stack(
            [cxcywh[:, 0] - cxcywh[:, 2] / 2, cxcywh[:, 1] - cxcywh[:, 3] / 2,
             cxcywh[:, 0] + cxcywh[:, 2] / 2, cxcywh[:, 1] + cxcywh[:, 3] / 2], axis=1
        ) * side
        xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, w)
        xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, h)
        obj = 1.0 / (1.0 + np.exp(-objectness[0].float().cpu().numpy().astype(np.float64)))
        prop_boxes = np.array([p.box_xyxy for p in proposals], dtype=np.float64).reshape(-1, 4)
        return OwlFrame(image_feats=image_feats.float(), boxes_xyxy=xyxy, objectness=obj, proposal_boxes=prop_boxes)

    def box_scores(self, frame: OwlFrame, phrase: str) -> npt.NDArray[np.float64]:
        """(P,) sigmoid score of every OWL box for one phrase."""
        q = self.torch.from_numpy(self.embed_texts([phrase])).to(self.device)[None]  # (1, 1, D)
        with self.torch.inference_mode():
            logits, _ = self.model.class_predictor(frame.image_feats, q, None)
        z = logits[0, :, 0].float().cpu().numpy().astype(np.float64)
        return 1.0 / (1.0 + np.exp(-z))

    def proposal_scores(self, frame: OwlFrame, phrase: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """(scores, matched IoU) per proposal: the best OWL box score among boxes with IoU >= match_iou."""
        s = self.box_scores(frame, phrase)
        iou = box_iou_matrix(frame.proposal_boxes, frame.boxes_xyxy)
        if iou.size == 0:
            return np.zeros(len(frame.proposal_boxes)), np.zeros(len(frame.proposal_boxes))
        matched = np.where(iou >= self.match_iou, s[None, :], 0.0)
        best = matched.argmax(axis=1)
        rows = np.arange(len(best))
        return matched[rows, best], iou[rows, best]
