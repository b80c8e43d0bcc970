"""Loading ``transformers`` checkpoints (CLIP, OWLv2) from a hub id or a local directory, one clear error."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from perception.models.base import ModelLoadError

CLIP_MEAN_STD = ([0.48145466, 0.4578275, 0.40821073], [0.26862954, 0.26130258, 0.27577711])


def looks_like_hub_id(spec: str) -> bool:
    """"owner/name": two non-empty parts, not a relative or absolute path."""
    parts = spec.split("/")
    return len(parts) == 2 and all(parts) and not spec.startswith((".", "/", "~"))


def looks_like_path(spec: str) -> bool:
    return spec.startswith((".", "/", "~")) or (os.sep in spec and not looks_like_hub_id(spec))


def hub_offline() -> bool:
    """Whether ``HF_HUB_OFFLINE`` asks for no hub access."""
    return os.environ.get("HF_HUB_OFFLINE", "0") not in ("0", "", "false", "False")


def load_image_normalisation(source: str, local_files_only: bool) -> tuple[list[float], list[float]]:
    """Image mean/std from a checkpoint's preprocessor config (OpenAI CLIP's values if absent)."""
    default = CLIP_MEAN_STD
    cfg_path = Path(source) / "preprocessor_config.json"
    try:
        if cfg_path.is_file():
            cfg = json.loads(cfg_path.read_text())
        else:
            from transformers.image_processing_base import ImageProcessingMixin

            cfg, _ = ImageProcessingMixin.get_image_processor_dict(source, local_files_only=local_files_only)
        return list(cfg.get("image_mean", default[0])), list(cfg.get("image_std", default[1]))
    except Exception:  # normalisation constants only: fall back to CLIP's
        return default


def load_checkpoint(
    model_cls: Any, kind: str, model_id_or_dir: str | Path, local_files_only: bool
) -> tuple[Any, Any, str, Path]:
    """(model, tokenizer, source, path) of a transformers checkpoint: a local directory or a hub id.

    Every failure is one :class:`ModelLoadError` that names the path or id: a file instead of a
    directory, a directory without config.json, a path that does not exist, or the loader's own error
    (with a hint when a hub id was asked for, since the hub may be unreachable here).
    """
    from transformers import AutoTokenizer

    spec = str(model_id_or_dir)
    path = Path(spec).expanduser()
    if path.exists():
        if not path.is_dir():
            raise ModelLoadError(f"{kind} model path {spec!r} is a file, not a checkpoint directory.")
        if not (path / "config.json").is_file():
            raise ModelLoadError(f"{kind} model directory {str(path)!r} has no config.json: not a transformers checkpoint.")
        source = str(path)
    elif looks_like_path(spec) or (local_files_only and not looks_like_hub_id(spec)):
        raise ModelLoadError(f"{kind} model directory {str(path)!r} does not exist.")
    else:
        source = spec
    try:
        model = model_cls.from_pretrained(source, local_files_only=local_files_only)
        tokenizer = AutoTokenizer.from_pretrained(source, local_files_only=local_files_only)
    except Exception as exc:  # any loader failure becomes one clear message
        where = "directory" if path.exists() else "id"
        hint = "" if path.exists() else " (offline? the hub may be unreachable; pass a local directory)"
        first_line = str(exc).splitlines()[0] if str(exc) else ""
        raise ModelLoadError(
            f"Could not load the {kind} checkpoint from {where} {source!r}{hint}: {type(exc).__name__}: {first_line}"
        ) from exc
    return model, tokenizer, source, path


def pooled(out: Any) -> Any:
    """The embedding of a transformers ``get_*_features`` call (v5 returns an output object)."""
    if hasattr(out, "pooler_output"):
        return out.pooler_output
    if isinstance(out, tuple | list):
        return out[0]
    return out
