"""Tiny random CLIP and OWLv2 checkpoints for tests, written offline to a directory.

Each loads like a hub checkpoint (``ClipEncoder(dir, local_files_only=True)``,
``OwlEncoder(dir, local_files_only=True)``): a config, random weights, a byte-level CLIP tokenizer and
an image processor config. Nothing is downloaded. (The runtime's ``random:PRESET`` specs use
:func:`perception.models.clip.build_random_clip`, which :func:`build_tiny_clip` calls.)
"""

from __future__ import annotations

import json
from pathlib import Path

from perception.models.checkpoint import CLIP_MEAN_STD
from perception.models.clip import build_random_clip, write_byte_clip_tokenizer_files


def build_tiny_clip(directory: str | Path, seed: int = 0) -> Path:
    """A tiny random CLIP (hidden 32, 2 layers, 32 px) for fast tests."""
    return build_random_clip(directory, preset="tiny", seed=seed)


def build_tiny_owl(directory: str | Path, seed: int = 0, image_size: int = 32, patch: int = 8) -> Path:
    """Write a tiny random OWLv2 checkpoint (``Owlv2ForObjectDetection``, byte-level CLIP tokenizer,
    preprocessor config) that ``OwlEncoder(dir, local_files_only=True)`` loads like a hub checkpoint."""
    import torch
    from transformers import CLIPTokenizer, Owlv2Config, Owlv2ForObjectDetection

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    vocab_path, merges_path = write_byte_clip_tokenizer_files(directory)
    tokenizer = CLIPTokenizer(vocab=str(vocab_path), merges=str(merges_path))
    eos_id = tokenizer.convert_tokens_to_ids("<|endoftext|>")
    bos_id = tokenizer.convert_tokens_to_ids("<|startoftext|>")
    config = Owlv2Config(
        text_config=dict(
            vocab_size=len(tokenizer), hidden_size=32, intermediate_size=64, num_hidden_layers=2,
            num_attention_heads=2, max_position_embeddings=16, eos_token_id=eos_id, bos_token_id=bos_id,
            pad_token_id=0,
        ),
        vision_config=dict(
            hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
            image_size=image_size, patch_size=patch,
        ),
        projection_dim=32,
    )
    torch.manual_seed(seed)
    model = Owlv2ForObjectDetection(config).eval()
    model.save_pretrained(directory)
    tokenizer.save_pretrained(directory)
    mean, std = CLIP_MEAN_STD
    (directory / "preprocessor_config.json").write_text(json.dumps({
        "image_processor_type": "Owlv2ImageProcessor",
        "do_pad": True, "do_resize": True, "do_normalize": True, "do_rescale": True, "rescale_factor": 1 / 255,
        "size": {"height": image_size, "width": image_size},
        "image_mean": mean, "image_std": std,
    }))
    if not vocab_path.exists():
        write_byte_clip_tokenizer_files(directory)
    return directory
