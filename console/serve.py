"""Serving the console on an address: the session, its GUI, the access gate and the token proxy.

:func:`start_console` is what ``pick-console`` runs: viser on an internal loopback port, the GUI bound
to the session with an :class:`access.AccessGate` (roles, message screening, deadman), and an
:class:`access.AuthProxy` on the public address that checks the token (over HTTPS when given a TLS
context). The rules it applies (a non-loopback address needs a token; the sign-in delays) live in
:mod:`access`; this module only puts the parts together.
"""

from __future__ import annotations

import contextlib
import io
import secrets
import ssl
from dataclasses import dataclass
from typing import TYPE_CHECKING

from access import bind_problem, url_host

if TYPE_CHECKING:
    import viser

    from access import AccessGate, AuthProxy, GateLimits, SignInLimits
    from console.gui.app import ConsoleGui
    from console.session import Session


@dataclass
class RunningConsole:
    """A console being served; :meth:`close` stops it (the session stays open: the caller closes it)."""

    session: Session
    server: viser.ViserServer
    gui: ConsoleGui
    gate: AccessGate
    proxy: AuthProxy
    host: str
    token: str | None

    @property
    def port(self) -> int:
        """The public port (the proxy's)."""
        return self.proxy.port

    @property
    def url(self) -> str:
        """What to open: ``http(s)://host:port/`` with the token, as the console prints it."""
        base = f"{self.proxy.scheme}://{url_host(self.host)}:{self.port}/"
        return base + (f"?token={self.token}" if self.token else "")

    def close(self) -> None:
        self.proxy.stop()
        self.gui.close()
        self.gate.close()
        self.server.stop()


def start_console(
    session: Session,
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    token: str | None,
    verbose: bool = False,
    max_connections: int = 32,
    ping_interval_s: float = 2.0,
    ping_timeout_s: float = 4.0,
    limits: GateLimits | None = None,
    sign_in: SignInLimits | None = None,
    ssl_context: ssl.SSLContext | None = None,
) -> RunningConsole:
    """Serve the console for ``session`` on ``host:port`` behind the token (see the module doc).
    ssl_context: serve HTTPS and WSS with it (:func:`access.tls_context`); None: plain HTTP.

    Raises ValueError for a host/token pair the bind rule refuses, ProxyError when the address
    cannot be bound, GateInstallError when this viser cannot be gated.
    """
    import viser

    from access import AccessGate, AuthProxy
    from console.gui.app import ConsoleGui

    problem = bind_problem(host, token)
    if problem is not None:
        raise ValueError(problem)
    secret = secrets.token_urlsafe(24)
    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner names the internal port: not for users
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=verbose)
    gate = gui = None
    try:
        gate = AccessGate(session, proxy_secret=secret, limits=limits)
        gate.install(server)
        gui = ConsoleGui(session, server, access=gate)
        proxy = AuthProxy(
            host,
            port,
            server.get_port(),
            token=token,
            upstream_secret=secret,
            on_event=gate.journal.write,
            max_connections=max_connections,
            ping_interval_s=ping_interval_s,
            ping_timeout_s=ping_timeout_s,
            sign_in=sign_in,
            ssl_context=ssl_context,
        )
        gate.peer_of = proxy.peer_of_upstream
        proxy.start()
    except BaseException:
        if gui is not None:
            gui.close()
        if gate is not None:
            gate.close()
        server.stop()
        raise
    return RunningConsole(session, server, gui, gate, proxy, host, token)
