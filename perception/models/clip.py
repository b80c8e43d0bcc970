"""CLIP backend: any ``transformers`` CLIP checkpoint, plus random-weight checkpoints for timing.

:class:`ClipEncoder` loads a hub id or a local directory; all crops of a frame go through one batched
forward and text embeddings are cached per string. :func:`build_random_clip` writes a complete,
randomly initialised checkpoint directory (model, byte-level tokenizer, image processor) offline, which
``ClipEncoder(dir, local_files_only=True)`` loads like a real one: ``--model random:vit-b32`` has the
compute of ``openai/clip-vit-base-patch32`` with useless weights (timing only); ``random:tiny`` is for
plumbing checks.
"""

from __future__ import annotations

import contextlib
import copy
import json
from pathlib import Path
from typing import Any

import numpy as np

from perception.models.base import (
    FloatArray,
    ProposalCrop,
    TextEmbeddingCache,
    l2_normalize,
    resize_square,
)
from perception.models.checkpoint import load_checkpoint, load_image_normalisation, pooled


class ClipEncoder:
    """A ``transformers`` CLIP checkpoint as a :class:`~perception.models.base.VisionLanguageEncoder`.

    ``model_id_or_dir``: hub id (needs the hub unless cached) or a local directory written by
    ``save_pretrained``. ``autocast_dtype``: e.g. ``torch.bfloat16`` for CPU autocast (fast on CPUs with
    AMX-bf16); with ``low_precision_weights`` (default) each tower runs from a copy cast to that dtype
    instead of autocasting the fp32 weights on every call. Counters for tests and benchmarks:
    ``image_forward_calls``, ``text_forward_calls``, ``text_cache_hits``.
    """

    def __init__(
        self,
        model_id_or_dir: str,
        device: str = "cpu",
        autocast_dtype: Any = None,
        local_files_only: bool = False,
        low_precision_weights: bool = True,
    ) -> None:
        import torch
        from transformers import CLIPModel

        model, tokenizer, source, path = load_checkpoint(CLIPModel, "CLIP", model_id_or_dir, local_files_only)
        self.torch = torch
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.tokenizer = tokenizer
        self.autocast_dtype = autocast_dtype
        self.low_precision_weights = bool(low_precision_weights)
        self._lowp: tuple[Any, Any, Any] | None = None
        self._lowp_txt: tuple[Any, Any, Any] | None = None
        self.source = source
        self.name = f"clip:{Path(source).name if path.exists() else source}"
        vcfg = model.config.vision_config
        self.image_size = int(vcfg.image_size)
        self.max_text_len = int(getattr(model.config.text_config, "max_position_embeddings", 77))
        mean, std = load_image_normalisation(source, local_files_only)
        self.mean = np.asarray(mean, dtype=np.float32)
        self.std = np.asarray(std, dtype=np.float32)
        scale = float(model.logit_scale.detach().exp().item()) if hasattr(model, "logit_scale") else 100.0
        self.logit_scale = float(min(max(scale, 1.0), 100.0))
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
        return int(self.model.config.projection_dim)

    def _autocast(self) -> Any:
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return self.torch.autocast(device_type=self.device.type, dtype=self.autocast_dtype)

    def preprocess(self, crops: list[ProposalCrop]) -> Any:
        arr = np.stack([resize_square(c.rgb, self.image_size) for c in crops]).astype(np.float32) / 255.0
        arr = (arr - self.mean) / self.std
        return self.torch.from_numpy(np.ascontiguousarray(arr.transpose(0, 3, 1, 2))).to(self.device)

    def _lowp_tower(self) -> tuple[Any, Any, Any] | None:
        """The image tower (vision model + projection) cast once to ``autocast_dtype``, or None.

        Autocast re-casts every weight on every forward; with ``low_precision_weights`` a cast copy
        of the image tower is kept instead (2 bytes per parameter of extra memory). The fp32 model
        stays untouched for fp32 callers.
        """
        dtype = self.autocast_dtype
        if dtype is None or not self.low_precision_weights:
            return None
        if self._lowp is None or self._lowp[0] is not dtype:
            vision = copy.deepcopy(self.model.vision_model).to(dtype).eval()
            proj = copy.deepcopy(self.model.visual_projection).to(dtype).eval()
            self._lowp = (dtype, vision, proj)
        return self._lowp

    def _lowp_text(self) -> tuple[Any, Any, Any] | None:
        """The text tower cast once to ``autocast_dtype`` (as :meth:`_lowp_tower`), or None."""
        dtype = self.autocast_dtype
        if dtype is None or not self.low_precision_weights:
            return None
        if self._lowp_txt is None or self._lowp_txt[0] is not dtype:
            text = copy.deepcopy(self.model.text_model).to(dtype).eval()
            proj = copy.deepcopy(self.model.text_projection).to(dtype).eval()
            self._lowp_txt = (dtype, text, proj)
        return self._lowp_txt

    def embed_crops(self, crops: list[ProposalCrop]) -> FloatArray:
        """(N, D) unit rows; one forward for all crops."""
        if not crops:
            return np.zeros((0, self.embedding_dim), dtype=np.float32)
        pixels = self.preprocess(crops)
        lowp = self._lowp_tower()
        with self.torch.inference_mode():
            if lowp is not None:
                dtype, vision, proj = lowp
                feats = proj(vision(pixel_values=pixels.to(dtype), return_dict=True).pooler_output)
            else:
                with self._autocast():
                    feats = pooled(self.model.get_image_features(pixel_values=pixels))
        self.image_forward_calls += 1
        return l2_normalize(feats.float().cpu().numpy())

    def _embed_text_batch(self, texts: list[str]) -> FloatArray:
        tok = self.tokenizer(texts, padding=True, truncation=True, max_length=self.max_text_len, return_tensors="pt")
        tok = {k: v.to(self.device) for k, v in tok.items() if k in ("input_ids", "attention_mask")}
        lowp = self._lowp_text()
        with self.torch.inference_mode():
            if lowp is not None:
                _, text_model, proj = lowp
                feats = proj(text_model(**tok, return_dict=True).pooler_output)
            else:
                with self._autocast():
                    feats = pooled(self.model.get_text_features(**tok))
        return l2_normalize(feats.float().cpu().numpy())

    def embed_texts(self, texts: list[str]) -> FloatArray:
        """(N, D) unit rows; cached per string."""
        return self.text_cache.embed(texts)


# --------------------------------------------------------------------------------------------------
# Random-weight checkpoints, written offline
# --------------------------------------------------------------------------------------------------

CLIP_PRESETS: dict[str, dict[str, int]] = {
    "tiny": dict(text_hidden=32, text_layers=2, text_heads=2, text_ffn=64, vision_hidden=32,
                 vision_layers=2, vision_heads=2, vision_ffn=64, image_size=32, patch=8, proj=32),
    "vit-b32": dict(text_hidden=512, text_layers=12, text_heads=8, text_ffn=2048, vision_hidden=768,
                    vision_layers=12, vision_heads=12, vision_ffn=3072, image_size=224, patch=32, proj=512),
}
"""Random CLIP sizes: 'tiny' (hidden 32, 2 layers, 32 px images, patch 8) and 'vit-b32' (the real
ViT-B/32 sizes)."""


def byte_level_unicode() -> list[str]:
    """The 256 printable stand-ins GPT-2/CLIP byte-level BPE uses for raw bytes, in byte order."""
    bs = [*range(ord("!"), ord("~") + 1), *range(ord("¡"), ord("¬") + 1), *range(ord("®"), ord("ÿ") + 1)]
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    table = dict(zip(bs, cs, strict=True))
    return [chr(table[b]) for b in range(256)]


def write_byte_clip_tokenizer_files(directory: str | Path) -> tuple[Path, Path]:
    """vocab.json (256 byte symbols, the same with </w>, two specials) + merges.txt (header only)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    symbols = byte_level_unicode()
    tokens = [*symbols, *(s + "</w>" for s in symbols), "<|startoftext|>", "<|endoftext|>"]
    vocab = {tok: i for i, tok in enumerate(tokens)}
    vocab_path = directory / "vocab.json"
    merges_path = directory / "merges.txt"
    vocab_path.write_text(json.dumps(vocab, ensure_ascii=False), encoding="utf-8")
    merges_path.write_text("#version: 0.2\n", encoding="utf-8")
    return vocab_path, merges_path


def build_random_clip(directory: str | Path, preset: str = "vit-b32", seed: int = 0) -> Path:
    """Write a randomly initialised CLIP checkpoint (model + tokenizer + image processor) to directory.

    preset: a key of :data:`CLIP_PRESETS`.
    """
    import torch
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, CLIPTokenizer

    if preset not in CLIP_PRESETS:
        raise ValueError(f"unknown CLIP preset {preset!r}; choose one of {sorted(CLIP_PRESETS)}")
    p = CLIP_PRESETS[preset]
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    vocab_path, merges_path = write_byte_clip_tokenizer_files(directory)
    tokenizer = CLIPTokenizer(vocab=str(vocab_path), merges=str(merges_path))
    vocab_size = len(tokenizer)
    eos_id = tokenizer.convert_tokens_to_ids("<|endoftext|>")
    bos_id = tokenizer.convert_tokens_to_ids("<|startoftext|>")
    config = CLIPConfig(
        text_config=dict(
            vocab_size=vocab_size, hidden_size=p["text_hidden"], intermediate_size=p["text_ffn"],
            num_hidden_layers=p["text_layers"], num_attention_heads=p["text_heads"],
            max_position_embeddings=77, eos_token_id=eos_id, bos_token_id=bos_id, pad_token_id=eos_id,
        ),
        vision_config=dict(
            hidden_size=p["vision_hidden"], intermediate_size=p["vision_ffn"],
            num_hidden_layers=p["vision_layers"], num_attention_heads=p["vision_heads"],
            image_size=p["image_size"], patch_size=p["patch"],
        ),
        projection_dim=p["proj"],
    )
    torch.manual_seed(seed)
    model = CLIPModel(config).eval()
    model.save_pretrained(directory)
    tokenizer.save_pretrained(directory)
    size = p["image_size"]
    processor = CLIPImageProcessor(size={"shortest_edge": size}, crop_size={"height": size, "width": size})
    processor.save_pretrained(directory)
    if not vocab_path.exists():  # tokenizer.json is what v5 saves; keep the slow-tokenizer files too
        write_byte_clip_tokenizer_files(directory)
    return directory
