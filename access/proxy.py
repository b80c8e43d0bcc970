"""The console's front door: a small HTTP + websocket reverse proxy that checks the session token.

viser broadcasts the scene and the GUI to every websocket that connects, so access is decided at the
connection, before viser sees it: viser listens on an internal port bound to loopback, and this
proxy listens on the public address (plain HTTP, or HTTPS and WSS when it is given an
:class:`ssl.SSLContext`). A request carries the token as ``?token=`` (the printed URL, as Jupyter's),
as the cookie the proxy sets when that URL is opened (HttpOnly, SameSite=Strict, ``Secure`` over
HTTPS, the token's HMAC rather than the token), or as ``Authorization: Bearer``. Tokens are compared
with :func:`hmac.compare_digest`.

- A valid token or cookie is checked first and always served at once, whatever other clients did
  (see :mod:`access.limits` for the sign-in rules and their reasons).
- Without the token: a page asks for it (no scene, no camera image, no controls); a websocket is
  refused in the handshake (HTTP 401), so not one viser message reaches it.
- A wrong token is answered after a delay that grows with the wrong tokens in a row from its
  address (:class:`access.limits.WrongTokenDelays`), and each is reported through ``on_event`` (the
  console records it in the session's event log; repeats fold into one line a second). When too many
  wrong attempts are waiting already, a wrong one is answered at once with 429.
- With the token: HTTP requests are fetched from viser and passed back; a websocket is joined to a
  websocket of its own to viser, carrying :data:`PROXY_SECRET_HEADER` (the gate closes connections to
  the internal port without it). Every browser message is decoded first: one that is not a viser
  message is dropped (and reported), so viser's reader never sees garbage. Pings every
  ``ping_interval_s`` close a connection whose browser went silent within
  ``ping_interval_s + ping_timeout_s``: the gate's deadman then stops the arm.
- A cross-site websocket (an ``Origin`` that is not this host) is refused; at most
  ``max_connections`` websockets at once. Without a token (loopback only), a request whose
  ``Host`` is not localhost or a loopback address is refused (DNS rebinding).

The proxy runs its own asyncio loop on a thread; :meth:`AuthProxy.start` raises :class:`ProxyError`
with a sentence when the address cannot be bound.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import html
import http
import ipaddress
import ssl
import threading
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass
from http.cookies import SimpleCookie
from types import MappingProxyType
from typing import Any

import websockets
import websockets.asyncio.client
import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

from access.limits import SignInLimits, WrongTokenDelays

PROXY_SECRET_HEADER = "X-Pick-Console-Proxy"
"""The header the proxy adds to its upstream connections; the gate closes any connection to viser's
internal port that lacks it (another local user bypassing the proxy)."""

EventCallback = Callable[[str, str, "str | None"], None]
"""on_event(text, level, fold_key): an access event to record. A refusal carries a fold key: the
console's journal records repeats of one key within a second as one line with a count."""

HANDSHAKE_TIMEOUT_S = 10.0
"""How long a client has to complete its request (a delayed wrong-token answer included)."""
MAX_CLIENT_MESSAGE_BYTES = 1 << 20
"""A browser sends small messages (clicks, poses, text); anything larger is refused."""
SECURITY_HEADERS: MappingProxyType[str, str] = MappingProxyType({
    "X-Frame-Options": "DENY",  # a framed console could trick the operator into clicking Execute
    "Content-Security-Policy": "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",  # the token may be in the address bar on the first visit
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
})


class ProxyError(RuntimeError):
    """The proxy could not start; the message says why."""


def cookie_value(token: str) -> str:
    """What the cookie holds: an HMAC of the token (the token itself never sits in the browser's jar)."""
    return hmac.new(token.encode(), b"pick-console session cookie", hashlib.sha256).hexdigest()


LOGIN_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>pick-console: sign in</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<style>body{{font-family:system-ui,sans-serif;max-width:34em;margin:4em auto;padding:0 1em;color:#222}}
input{{font-size:1em;padding:.4em;width:100%;box-sizing:border-box}} button{{font-size:1em;margin-top:.8em;padding:.4em 1.2em}}
.note{{color:#a00}}</style></head>
<body><h1>pick-console</h1>
<p>This console drives a robot arm. Enter the session token: it is printed in the terminal that
started the console (the URL ending in <code>?token=...</code>).</p>
{note}
<form method="get" action="/"><label for="token">Token</label>
<input id="token" name="token" type="password" autocomplete="off" autofocus required>
<button type="submit">Open the console</button></form></body></html>
"""


@dataclass
class ProxyStats:
    """What the proxy turned away (read by tests and benchmarks)."""

    failed_tokens: int = 0
    """Wrong tokens, all told."""
    delayed_tokens: int = 0
    """Wrong tokens answered after a delay."""
    turned_away: int = 0
    """Wrong tokens answered at once with 429 (too many were waiting)."""
    refused_websockets: int = 0
    refused_cross_origin: int = 0
    dropped_messages: int = 0
    accepted_websockets: int = 0


class AuthProxy:
    """Token check in front of a viser server on ``127.0.0.1:upstream_port`` (see the module doc)."""

    def __init__(
        self,
        host: str,
        port: int,
        upstream_port: int,
        *,
        token: str | None,
        upstream_secret: str,
        on_event: EventCallback | None = None,
        max_connections: int = 32,
        ping_interval_s: float = 2.0,
        ping_timeout_s: float = 4.0,
        sign_in: SignInLimits | None = None,
        ssl_context: ssl.SSLContext | None = None,
        validate_message: Callable[[bytes], str | None] | None = None,
    ) -> None:
        """token None: no token (only for loopback; the CLI enforces that). sign_in: how wrong
        tokens are slowed. ssl_context: serve HTTPS and WSS with it (None: plain HTTP).
        validate_message(raw): why a browser message must not reach viser, or None (default: it
        must decode as one)."""
        self.host, self.requested_port, self.upstream_port = host, int(port), int(upstream_port)
        self.token = token
        self.upstream_secret = upstream_secret
        self.on_event = on_event
        self.max_connections = int(max_connections)
        self.ping_interval_s, self.ping_timeout_s = float(ping_interval_s), float(ping_timeout_s)
        self.sign_in = WrongTokenDelays(sign_in)
        if self.sign_in.limits.max_delay_s >= HANDSHAKE_TIMEOUT_S:
            raise ValueError(f"sign_in.max_delay_s must stay below the {HANDSHAKE_TIMEOUT_S:g} s handshake timeout")
        self.ssl_context = ssl_context
        self.validate_message = validate_message or viser_message_problem
        self.stats = ProxyStats()
        self.port = 0
        self._cookie_name = "pick_console"
        self._cookie = cookie_value(token) if token else ""
        self._peers: dict[int, str] = {}
        self._connections = 0
        self._static: dict[tuple[str, bool], Response] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._ready = threading.Event()

    # ------------------------------------------------------------------ lifetime
    def start(self, timeout_s: float = 30.0) -> None:
        self._thread = threading.Thread(target=self._run, name="console-auth-proxy", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ProxyError(f"the console's listener on {self.host}:{self.requested_port} did not start in {timeout_s:.0f} s")
        if self._error is not None:
            error = self._error
            reason = getattr(error, "strerror", None) or str(error)
            raise ProxyError(f"cannot listen on {self.host}:{self.requested_port}: {reason}") from error

    def stop(self, timeout_s: float = 10.0) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(timeout_s)

    def peer_of_upstream(self, local_port: int) -> str | None:
        """The browser address behind the proxy's upstream connection from ``local_port``."""
        return self._peers.get(int(local_port))

    @property
    def connections(self) -> int:
        return self._connections

    @property
    def scheme(self) -> str:
        """"https" when the proxy serves TLS, else "http"."""
        return "https" if self.ssl_context is not None else "http"

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._serve())
        except BaseException as exc:
            self._error = exc
        finally:
            self._ready.set()
            loop.close()

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        server = await websockets.asyncio.server.serve(
            self._handle,
            self.host,
            self.requested_port,
            process_request=self._process_request,
            select_subprotocol=lambda _conn, offered: next(
                (websockets.Subprotocol(p) for p in offered if p.startswith("viser-v")), None
            ),
            ssl=self.ssl_context,
            max_size=MAX_CLIENT_MESSAGE_BYTES,
            compression=None,
            ping_interval=self.ping_interval_s,
            ping_timeout=self.ping_timeout_s,
            open_timeout=HANDSHAKE_TIMEOUT_S,
            close_timeout=2.0,
        )
        sockets = server.sockets
        self.port = sockets[0].getsockname()[1] if sockets else self.requested_port
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            server.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(server.wait_closed(), 5.0)

    # ------------------------------------------------------------------ events
    def _event(self, text: str, level: str = "WARN", *, key: str | None = None) -> None:
        """Report an access event; ``key`` marks a refusal (repeats of it fold into one line)."""
        if self.on_event is not None:
            with contextlib.suppress(Exception):
                self.on_event(text, level, key)

    # ------------------------------------------------------------------ HTTP and the handshake
    def _presented(self, request: Request) -> tuple[str | None, str | None]:
        """(token from the query or an Authorization header, cookie value) as the client sent them."""
        query = urllib.parse.urlsplit(request.path).query
        tokens = urllib.parse.parse_qs(query).get("token")
        token = tokens[0] if tokens else None
        auth = request.headers.get("Authorization", "")
        if token is None and auth.lower().startswith("bearer "):
            token = auth[7:].strip()
        cookie = None
        raw = request.headers.get("Cookie")
        if raw:
            jar: SimpleCookie = SimpleCookie()
            with contextlib.suppress(Exception):
                jar.load(raw)
            morsel = jar.get(self._cookie_name)
            cookie = morsel.value if morsel is not None else None
        return token, cookie

    def _token_ok(self, token: str) -> bool:
        assert self.token is not None
        return hmac.compare_digest(token.encode("utf-8", "surrogatepass"), self.token.encode())

    def _cookie_ok(self, cookie: str) -> bool:
        return bool(self._cookie) and hmac.compare_digest(cookie.encode("utf-8", "surrogatepass"), self._cookie.encode())

    async def _process_request(self, connection: Any, request: Request) -> Response | None:
        remote = str(connection.remote_address[0]) if connection.remote_address else "?"
        for name in ("Host", "Upgrade", "Origin", "Cookie", "Authorization"):
            if len(request.headers.get_all(name)) > 1:
                return self._plain(http.HTTPStatus.BAD_REQUEST, f"More than one {name} header.\n")
        is_websocket = request.headers.get("Upgrade", "").lower() == "websocket"
        path = urllib.parse.urlsplit(request.path).path or "/"
        if self.token is None and not self._loopback_host(request.headers.get("Host", "")):
            # Without a token only this machine's own names are served: a web page that rebinds its
            # domain to 127.0.0.1 (DNS rebinding) must not reach an open console.
            self._event(f"access: refused a request for host {request.headers.get('Host', '')!r} from {remote}",
                        key=f"host:{remote}")
            return self._plain(http.HTTPStatus.FORBIDDEN, "Without a token this console answers only to localhost.\n")
        # A valid credential first, and nothing else in its way (see access.limits, rule 1).
        token, cookie = self._presented(request) if self.token is not None else (None, None)
        via_query = token is not None and self._token_ok(token)
        authorised = self.token is None or via_query or (cookie is not None and self._cookie_ok(cookie))
        if not authorised and token is not None:
            return await self._wrong_token(remote, is_websocket)

        if is_websocket:
            if not authorised:
                self.stats.refused_websockets += 1
                self._event(f"access: refused a websocket without the token from {remote}", key=f"ws:{remote}")
                return self._plain(http.HTTPStatus.UNAUTHORIZED, "This console needs its token.\n")
            origin = request.headers.get("Origin")
            if origin is not None and not self._same_origin(origin, request.headers.get("Host", "")):
                self.stats.refused_cross_origin += 1
                self._event(f"access: refused a cross-site websocket from {remote} (Origin {origin})",
                            key=f"origin:{remote}")
                return self._plain(http.HTTPStatus.FORBIDDEN, "Cross-site connections are refused.\n")
            if self._connections >= self.max_connections:
                return self._plain(http.HTTPStatus.SERVICE_UNAVAILABLE,
                                   f"Too many viewers ({self.max_connections}); close a tab and retry.\n")
            return None  # go on with the websocket handshake

        if not authorised:
            return self._login(http.HTTPStatus.OK if path == "/" else http.HTTPStatus.UNAUTHORIZED, "")
        if via_query:  # set the cookie and drop the token from the address bar
            headers = Headers(SECURITY_HEADERS)
            headers["Location"] = path
            secure = "; Secure" if self.ssl_context is not None else ""  # over HTTPS: never sent in clear
            headers["Set-Cookie"] = f"{self._cookie_name}={self._cookie}; HttpOnly; SameSite=Strict; Path=/{secure}"
            headers["Content-Length"] = "0"
            return Response(http.HTTPStatus.SEE_OTHER, "See Other", headers, b"")
        return await self._fetch(path, "gzip" in request.headers.get("Accept-Encoding", ""))

    async def _wrong_token(self, remote: str, is_websocket: bool) -> Response:
        """Refuse a wrong token: after the delay its address has earned, or at once (429) when too
        many wrong attempts are waiting already. Recorded either way (repeats fold)."""
        self.stats.failed_tokens += 1
        attempt = self.sign_in.attempt(remote)
        if not attempt.admitted:
            self.stats.turned_away += 1
            self._event(
                f"access: refused a wrong token from {remote} ({attempt.streak} in a row) at once with 429: "
                f"{self.sign_in.limits.max_waiting} wrong attempts are waiting already",
                key=f"busy:{remote}",
            )
            return self._plain(http.HTTPStatus.TOO_MANY_REQUESTS,
                               "Too many wrong tokens at once: wait a few seconds and try again.\n")
        self.stats.delayed_tokens += 1
        self._event(
            f"access: refused a wrong token from {remote} ({attempt.streak} in a row; answered after {attempt.delay_s:.2f} s)",
            key=f"token:{remote}",
        )
        try:
            await asyncio.sleep(attempt.delay_s)
        finally:
            self.sign_in.done()
        if is_websocket:
            self.stats.refused_websockets += 1
            return self._plain(http.HTTPStatus.UNAUTHORIZED, "Wrong token.\n")
        return self._login(http.HTTPStatus.UNAUTHORIZED, "The token was wrong. Check the URL the console printed.")

    @staticmethod
    def _loopback_host(host: str) -> bool:
        name = urllib.parse.urlsplit(f"//{host}").hostname or ""
        if name == "localhost":
            return True
        try:
            return ipaddress.ip_address(name).is_loopback
        except ValueError:
            return False

    @staticmethod
    def _same_origin(origin: str, host: str) -> bool:
        parsed = urllib.parse.urlsplit(origin)
        return bool(host) and parsed.netloc.lower() == host.lower()

    def _plain(self, status: http.HTTPStatus, text: str) -> Response:
        body = text.encode()
        headers = Headers(SECURITY_HEADERS)
        headers["Content-Type"] = "text/plain; charset=utf-8"
        headers["Content-Length"] = str(len(body))
        return Response(status.value, status.phrase, headers, body)

    def _login(self, status: http.HTTPStatus, note: str) -> Response:
        body = LOGIN_PAGE.format(note=f'<p class="note">{html.escape(note)}</p>' if note else "").encode()
        headers = Headers(SECURITY_HEADERS)
        headers["Content-Type"] = "text/html; charset=utf-8"
        headers["Content-Length"] = str(len(body))
        return Response(status.value, status.phrase, headers, body)

    async def _fetch(self, path: str, gzip: bool) -> Response:
        """GET ``path`` from viser's own HTTP server (the client page; cached, it never changes)."""
        key = (path, gzip)
        cached = self._static.get(key)
        if cached is not None:
            return cached
        try:
            reader, writer = await asyncio.wait_for(asyncio.open_connection("127.0.0.1", self.upstream_port), 5.0)
        except (TimeoutError, OSError):
            return self._plain(http.HTTPStatus.BAD_GATEWAY, "The console is not ready.\n")
        try:
            quoted = urllib.parse.quote(path, safe="/._-~")
            head = (
                f"GET {quoted} HTTP/1.1\r\nHost: 127.0.0.1:{self.upstream_port}\r\n"
                f"Accept-Encoding: {'gzip' if gzip else 'identity'}\r\n{PROXY_SECRET_HEADER}: {self.upstream_secret}\r\n"
                "Connection: close\r\n\r\n"
            )
            writer.write(head.encode("ascii"))
            await writer.drain()
            raw = await asyncio.wait_for(reader.read(-1), 30.0)
        except (TimeoutError, OSError, UnicodeEncodeError):
            return self._plain(http.HTTPStatus.BAD_GATEWAY, "The console did not answer.\n")
        finally:
            writer.close()
        head_bytes, _, body = raw.partition(b"\r\n\r\n")
        lines = head_bytes.decode("latin-1").split("\r\n")
        try:
            status = int(lines[0].split()[1])
        except (IndexError, ValueError):
            return self._plain(http.HTTPStatus.BAD_GATEWAY, "The console answered badly.\n")
        headers = Headers(SECURITY_HEADERS)
        for line in lines[1:]:
            name, _, value = line.partition(":")
            if name.lower() in ("content-type", "content-encoding"):
                headers[name] = value.strip()
        headers["Content-Length"] = str(len(body))
        response = Response(status, http.HTTPStatus(status).phrase if status in http.HTTPStatus._value2member_map_ else "",
                            headers, body)
        if status == 200 and len(self._static) < 64:
            self._static[key] = response
        return response

    # ------------------------------------------------------------------ the websocket
    async def _handle(self, connection: websockets.asyncio.server.ServerConnection) -> None:
        remote = str(connection.remote_address[0]) if connection.remote_address else "?"
        self._connections += 1
        self.stats.accepted_websockets += 1
        subprotocol = connection.subprotocol
        path = urllib.parse.urlsplit(connection.request.path if connection.request else "/").path or "/"
        local_port: int | None = None
        try:
            async with websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{self.upstream_port}{path}",
                subprotocols=[subprotocol] if subprotocol else None,
                additional_headers={PROXY_SECRET_HEADER: self.upstream_secret},
                max_size=None,
                compression=None,
                ping_interval=None,
                open_timeout=10.0,
                close_timeout=2.0,
            ) as upstream:
                local = upstream.local_address
                local_port = int(local[1]) if local else None
                if local_port is not None:
                    self._peers[local_port] = remote

                async def browser_to_viser() -> None:
                    async for message in connection:
                        problem = (
                            "a text frame" if isinstance(message, str) else self.validate_message(bytes(message))
                        )
                        if problem is not None:
                            self.stats.dropped_messages += 1
                            self._event(f"access: refused a malformed message from {remote}: {problem}",
                                        key=f"bad:{remote}")
                            continue
                        await upstream.send(message)

                async def viser_to_browser() -> None:
                    async for message in upstream:
                        await connection.send(message)

                tasks = [asyncio.create_task(browser_to_viser()), asyncio.create_task(viser_to_browser())]
                try:
                    await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
                finally:
                    for task in tasks:
                        task.cancel()
                    await asyncio.gather(*tasks, return_exceptions=True)
        except (TimeoutError, OSError, websockets.exceptions.WebSocketException):
            pass  # viser gone or the browser gone: both sides close
        finally:
            self._connections -= 1
            if local_port is not None:
                self._peers.pop(local_port, None)
            with contextlib.suppress(Exception):
                await connection.close()


def viser_message_problem(raw: bytes) -> str | None:
    """Why ``raw`` is not a message viser's reader accepts (None: it decodes as one)."""
    from viser import _messages as vm

    try:
        vm.Message.deserialize(raw)
    except Exception as exc:
        return f"not a viser message ({type(exc).__name__})"
    return None
