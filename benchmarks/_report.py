"""Output shared by the benchmarks: the JSON report goes to stdout and, when asked, to a file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


def write_report(payload: Any, path: Path | None, *, echo: bool = True) -> str:
    """Serialise ``payload`` as indented JSON; print it (unless ``echo`` is False) and write it to
    ``path`` (parents created) when one is given. Returns the text."""
    text = json.dumps(payload, indent=2)
    if echo:
        print(text)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")
    return text
