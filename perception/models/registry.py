"""The one factory for ``--model``: a spec string -> a vision-language encoder.

Specs (see :func:`make_encoder`):

    embedded            the trained embedded model, shipped weights (the default)
    embedded:PATH       other embedded weights: a .safetensors file or a directory holding embedded.safetensors
    attributes          measured colour / size / shape words matched with MiniLM
    random:PRESET       a random-weight CLIP written to a temporary directory (vit-b32: timing; tiny: plumbing)
    owl:ID_OR_DIR       OWLv2 (a local directory whose config says ``owlv2`` is recognised without the prefix)
    ID_OR_DIR           any transformers CLIP checkpoint: a local directory or a hub id "owner/name"

Backends load lazily: torch and transformers are imported only when an encoder is built.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path
from typing import Any

from perception.models.base import ModelLoadError, VisionLanguageEncoder
from perception.models.checkpoint import hub_offline, looks_like_hub_id, looks_like_path

DEFAULT_SPEC = "embedded"
"""The default backend: the small model trained on the sim's renders, shipped, offline."""

SPEC_HELP = (
    "'embedded' (the default), 'embedded:PATH', 'attributes', 'random:vit-b32' or 'random:tiny', "
    "'owl:ID_OR_DIR', or a CLIP checkpoint: a local directory or a hub id 'owner/name'"
)


def _is_owl_dir(spec: str) -> bool:
    config = Path(spec).expanduser() / "config.json"
    if not config.is_file():
        return False
    try:
        return json.loads(config.read_text()).get("model_type") == "owlv2"
    except (OSError, ValueError, AttributeError):  # unreadable or not a JSON object: the CLIP loader reports it
        return False


def make_encoder(spec: str | None = None, device: str = "cpu", autocast_dtype: Any = None) -> VisionLanguageEncoder:
    """Build the encoder a spec string names (see the module doc; None or "default": :data:`DEFAULT_SPEC`).
    Raises :class:`ModelLoadError` for a spec that names nothing known and for a model that cannot be
    loaded, naming the path or id."""
    spec = (spec or DEFAULT_SPEC).strip()
    if spec == "default":
        spec = DEFAULT_SPEC
    if spec.startswith("owl:") or _is_owl_dir(spec):
        from perception.models.owl import OwlEncoder

        source = spec.removeprefix("owl:")
        local = Path(source).expanduser().exists()
        return OwlEncoder(source, device=device, autocast_dtype=autocast_dtype, local_files_only=local or hub_offline())
    if spec in ("attributes", "attribute"):
        from perception.models.attributes import AttributeEncoder

        return AttributeEncoder()
    if spec == "embedded" or spec.startswith("embedded:"):
        from perception.models.embedded.encoder import EmbeddedEncoder  # imports torch

        path = spec.split(":", 1)[1] if ":" in spec else None
        if path is not None and Path(path).expanduser().is_dir():
            path = str(Path(path).expanduser() / "embedded.safetensors")
        return EmbeddedEncoder(path, device=device)
    from perception.models.clip import CLIP_PRESETS, ClipEncoder, build_random_clip

    if spec.startswith("random:"):
        preset = spec.split(":", 1)[1]
        if preset not in CLIP_PRESETS:
            raise ModelLoadError(f"Unknown random CLIP preset {preset!r}; choose one of {sorted(CLIP_PRESETS)}.")
        directory = build_random_clip(Path(tempfile.mkdtemp(prefix=f"clip-{preset}-")), preset=preset)
        return ClipEncoder(str(directory), device=device, autocast_dtype=autocast_dtype, local_files_only=True)
    if not (Path(spec).expanduser().exists() or looks_like_path(spec) or looks_like_hub_id(spec)):
        raise ModelLoadError(f"Unknown model {spec!r}: not a backend name, a directory or a hub id. Choose {SPEC_HELP}.")
    return ClipEncoder(spec, device=device, autocast_dtype=autocast_dtype, local_files_only=hub_offline())
