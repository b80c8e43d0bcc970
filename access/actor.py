"""Who a command runs for: the client (and role) the gate names, which every recorded action carries.

The gate sets the actor around each command it lets through (:func:`acting_as`); the session reads it
(:func:`current_actor`, :func:`with_actor`) when it records what it did. A :class:`~contextvars.ContextVar`
holds it, so a command running on one thread never sees another thread's actor, and a block that ends
puts the previous actor back.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_ACTOR: ContextVar[str | None] = ContextVar("pick_console_actor", default=None)


@contextmanager
def acting_as(actor: str | None) -> Iterator[None]:
    """Run the block on behalf of ``actor`` (e.g. "client 3, operator"); None leaves it unset."""
    token = _ACTOR.set(actor)
    try:
        yield
    finally:
        _ACTOR.reset(token)


def current_actor() -> str | None:
    """Who the running command is for (see :func:`acting_as`), or None (a script, a test)."""
    return _ACTOR.get()


def with_actor(text: str) -> str:
    """``text`` with the current actor appended, as the session records it."""
    actor = _ACTOR.get()
    return f"{text} [{actor}]" if actor else text
