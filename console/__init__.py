"""The operator console: a headless Session (state machine) and a thin viser GUI bound to it."""

from console.session import EpisodeRecord, Session, SessionConfig, SessionError, SessionEvent

__all__ = ["EpisodeRecord", "Session", "SessionConfig", "SessionError", "SessionEvent"]
