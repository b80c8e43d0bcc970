"""The operator console: a headless Session (state machine) and a thin viser GUI bound to it.

The names are loaded on first use, so that `pick-console --help` and `pick-console replay` answer
without importing pybullet and torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from console.events import SessionEvent
    from console.session import Session, SessionConfig, SessionError
    from console.snapshot import EpisodeRecord, SessionSnapshot

__all__ = ["EpisodeRecord", "Session", "SessionConfig", "SessionError", "SessionEvent", "SessionSnapshot"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from console import session

        return getattr(session, name)
    raise AttributeError(f"module 'console' has no attribute {name!r}")
