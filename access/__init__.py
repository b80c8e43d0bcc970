"""Access control for the console: who may connect, who may command, and what a message may hold.

The console commands a robot arm, so nothing is served without a check of who is there:

- :mod:`access.network`: the token, bind and TLS rules (what may be served on which address).
- :mod:`access.proxy`: the front door, a token-checking HTTP + websocket proxy in front of viser
  (the sign-in page, the cookie, the growing delay for wrong tokens, HTTPS).
- :mod:`access.control`: the rule of one operator and many observers, and how control passes.
- :mod:`access.gate`: that rule and the screening enforced on a viser server, before viser handles
  a message; the deadman. :mod:`access.panel` is each client's own Control panel.
- :mod:`access.screening`: which messages and values are acceptable at all.
- :mod:`access.limits`: message rates, input bounds, and the sign-in rules (with their reasons).
- :mod:`access.journal`: access events written to the session's log off the websocket loop.
- :mod:`access.actor`: the client and role a command runs for, which every recorded action names.

Layering: access sits below the console (the console imports it; it imports none of console,
pipeline, sim, perception, manipulation, recordings or ros). It reaches the session through the
small :class:`access.gate.GatedSession` protocol.

The names below are the public API. The ones from modules that import viser or websockets
(gate, panel, screening, proxy) load on first use, so that the CLI can check its flags with
:mod:`access.network` and :mod:`access.limits` without loading the web stack.
"""

from __future__ import annotations

import importlib
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

from access.actor import acting_as, current_actor, with_actor
from access.control import AccessDenied, ChangeKind, ControlAction, ControlChange, ControlState, Role
from access.journal import AGGREGATE_WINDOW_S, Journal
from access.limits import (
    MAX_NUMBER,
    MAX_PIXEL,
    MAX_POSE_DISTANCE_M,
    MAX_TEXT_CHARS,
    GateLimits,
    SignInLimits,
    TokenBucket,
    WrongAttempt,
    WrongTokenDelays,
)
from access.network import (
    MIN_TOKEN_CHARS,
    TOKEN_ENV,
    EncryptedKeyError,
    bind_problem,
    exposure,
    host_addresses,
    is_loopback,
    new_token,
    port_problem,
    tls_context,
    tls_problem,
    token_problem,
    url_host,
)

if TYPE_CHECKING:
    from access.gate import AccessGate, GatedSession, GateInstallError, current_client
    from access.panel import ClientPanel
    from access.proxy import PROXY_SECRET_HEADER, AuthProxy, ProxyError, ProxyStats, cookie_value
    from access.screening import (
        BLOCKED_MESSAGES,
        click_message_problem,
        form_message_problem,
        gui_value_problem,
        pose_message_problem,
    )

_LAZY: MappingProxyType[str, str] = MappingProxyType(
    {
        "AccessGate": "access.gate",
        "GatedSession": "access.gate",
        "GateInstallError": "access.gate",
        "current_client": "access.gate",
        "ClientPanel": "access.panel",
        "PROXY_SECRET_HEADER": "access.proxy",
        "AuthProxy": "access.proxy",
        "ProxyError": "access.proxy",
        "ProxyStats": "access.proxy",
        "cookie_value": "access.proxy",
        "BLOCKED_MESSAGES": "access.screening",
        "click_message_problem": "access.screening",
        "form_message_problem": "access.screening",
        "gui_value_problem": "access.screening",
        "pose_message_problem": "access.screening",
    }
)
"""Public names whose modules import viser or websockets: name -> module, loaded on first use."""


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'access' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)


__all__ = [
    "AGGREGATE_WINDOW_S",
    "BLOCKED_MESSAGES",
    "MAX_NUMBER",
    "MAX_PIXEL",
    "MAX_POSE_DISTANCE_M",
    "MAX_TEXT_CHARS",
    "MIN_TOKEN_CHARS",
    "PROXY_SECRET_HEADER",
    "TOKEN_ENV",
    "AccessDenied",
    "AccessGate",
    "AuthProxy",
    "ChangeKind",
    "ClientPanel",
    "ControlAction",
    "ControlChange",
    "ControlState",
    "EncryptedKeyError",
    "GateInstallError",
    "GateLimits",
    "GatedSession",
    "Journal",
    "ProxyError",
    "ProxyStats",
    "Role",
    "SignInLimits",
    "TokenBucket",
    "WrongAttempt",
    "WrongTokenDelays",
    "acting_as",
    "bind_problem",
    "click_message_problem",
    "cookie_value",
    "current_actor",
    "current_client",
    "exposure",
    "form_message_problem",
    "gui_value_problem",
    "host_addresses",
    "is_loopback",
    "new_token",
    "port_problem",
    "pose_message_problem",
    "tls_context",
    "tls_problem",
    "token_problem",
    "url_host",
    "with_actor",
]
