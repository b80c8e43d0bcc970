"""Serving the console on an address: token, bind rules, the auth proxy, the access gate, the GUI.

:func:`start_console` is what ``pick-console`` runs: viser on an internal loopback port, the GUI
bound to the session with an :class:`console.access.AccessGate` (roles, message screening, deadman),
and a :class:`console.auth_proxy.AuthProxy` on the public address that checks the token. The bind
rule (:func:`bind_problem`): a non-loopback address needs a token.

The helpers at the top import nothing heavy: the CLI checks its flags with them before loading
torch and pybullet.
"""

from __future__ import annotations

import contextlib
import io
import ipaddress
import secrets
import socket
import string
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import viser

    from console.access import AccessGate, GateLimits
    from console.auth_proxy import AuthProxy
    from console.gui.app import ConsoleGui
    from console.session import Session

TOKEN_ENV = "PICK_CONSOLE_TOKEN"
MIN_TOKEN_CHARS = 16
TOKEN_ALPHABET = frozenset(string.ascii_letters + string.digits + "-._~")
"""URL-safe characters (what :func:`secrets.token_urlsafe` draws from, plus '.' and '~')."""
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})


def new_token() -> str:
    """A fresh session token (32 URL-safe characters, 192 bits)."""
    return secrets.token_urlsafe(24)


def token_problem(token: str, source: str) -> str | None:
    """Why ``token`` is not acceptable (None: fine). source: where it came from, for the message."""
    if len(token) < MIN_TOKEN_CHARS:
        return f"{source} must be at least {MIN_TOKEN_CHARS} characters (got {len(token)}); leave it unset to get a random one"
    if not set(token) <= TOKEN_ALPHABET:
        return f"{source} may only hold letters, digits and - . _ ~ (it travels in a URL)"
    return None


def host_addresses(host: str) -> list[str] | None:
    """The IP addresses ``host`` stands for (None: not an address or a resolvable name)."""
    if host in WILDCARD_HOSTS:
        return [host or "0.0.0.0"]
    try:
        return [str(ipaddress.ip_address(host))]
    except ValueError:
        pass
    if len(host) > 253 or not all(part and len(part) <= 63 for part in host.split(".")) or not set(host) <= set(
        string.ascii_letters + string.digits + "-."
    ):
        return None
    try:
        infos = socket.getaddrinfo(host, None, proto=socket.IPPROTO_TCP)
    except (OSError, UnicodeError):
        return None
    return sorted({str(info[4][0]) for info in infos})


def is_loopback(host: str) -> bool:
    """True when ``host`` only reaches this machine (127.0.0.0/8, ::1, or a name resolving only to them)."""
    addresses = host_addresses(host)
    if not addresses:
        return False
    try:
        return all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addresses)
    except ValueError:
        return False


def bind_problem(host: str, token: str | None) -> str | None:
    """The bind rule: anything but loopback needs a token. None when serving is allowed."""
    if host_addresses(host) is None:
        return f"--host {host!r} is not an IP address or a name this machine can resolve"
    if token is None and not is_loopback(host):
        return (
            f"refusing to serve on {host} without a token: anyone who can reach that address could drive the arm. "
            "Drop --no-token (a token is generated and printed), or set one with --token / "
            f"{TOKEN_ENV}, or bind 127.0.0.1"
        )
    return None


def port_problem(host: str, port: int) -> str | None:
    """Can ``host:port`` be listened on right now? (checked before the slow start-up)"""
    if port == 0:
        return None
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host or "0.0.0.0", port))
    except OSError as exc:
        return f"cannot listen on {host}:{port}: {exc.strerror or exc}"
    return None


def url_host(host: str) -> str:
    """The host as it goes in a URL (IPv6 in brackets; the wildcard shown as this machine's name)."""
    if host in WILDCARD_HOSTS:
        return socket.gethostname() or "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def exposure(host: str) -> str:
    """Who can reach ``host``, in words."""
    if is_loopback(host):
        return "this machine only"
    if host in WILDCARD_HOSTS:
        return "every network this machine is on"
    return f"the network of {host}"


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
        base = f"http://{url_host(self.host)}:{self.port}/"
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
) -> RunningConsole:
    """Serve the console for ``session`` on ``host:port`` behind the token (see the module doc).

    Raises ValueError for a host/token pair the bind rule refuses, ProxyError when the address
    cannot be bound, GateInstallError when this viser cannot be gated.
    """
    import viser

    from console.access import AccessGate
    from console.auth_proxy import AuthProxy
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
