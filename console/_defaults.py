"""Defaults shared by the CLI and the session, in a module light enough for `--help` to import."""

from __future__ import annotations

DEFAULT_MODEL = "embedded"
"""The console's default backend: the small model trained on the sim's renders, shipped in
perception/weights (offline)."""
