"""The front door: without the token a client gets a sign-in page and no scene; with it, the console.

A raw websocket client (what a browser's page would open, or a script) proves the point at the
wire: refused in the handshake, not one viser message. Wrong tokens are slowed, never a lockout of
the right one; HTTPS with a self-signed certificate made for the test. All traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import dataclasses
import http.client
import ssl
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
import websockets
import websockets.sync.client

from access import PROXY_SECRET_HEADER, SignInLimits, WrongTokenDelays, tls_context
from benchmarks.fuzz import parse_folded
from benchmarks.viser_client import SUBPROTOCOL, RawClient
from console.serve import RunningConsole
from tests.support.served import (
    OPENSSL,
    TEST_TOKEN,
    recorded_events,
    self_signed_certificate,
    served_console,
    wait_until,
)

SCENE_TYPES = {"PointCloudMessage", "GuiImageMessage", "BackgroundImageMessage", "CameraFrustumMessage", "GuiButtonMessage"}


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningConsole]:
    with served_console(tmp_path_factory.mktemp("net") / "net.rrd") as running:
        yield running


def ws_url(console: RunningConsole, query: str = "") -> str:
    return f"ws://127.0.0.1:{console.port}/{query}"


def refused_status(url: str, headers: dict[str, str] | None = None) -> int:
    """The HTTP status a websocket handshake to ``url`` is refused with (fails if it is accepted)."""
    with pytest.raises(websockets.exceptions.InvalidStatus) as refused:
        websockets.sync.client.connect(
            url, subprotocols=[websockets.Subprotocol(SUBPROTOCOL)], additional_headers=headers, open_timeout=10
        )
    return refused.value.response.status_code


def http_get(console: RunningConsole, path: str, headers: dict[str, str] | None = None) -> http.client.HTTPResponse:
    connection = http.client.HTTPConnection("127.0.0.1", console.port, timeout=30)
    connection.request("GET", path, headers=headers or {})
    return connection.getresponse()


def test_a_websocket_without_the_token_gets_no_scene_data(console: RunningConsole) -> None:
    assert refused_status(ws_url(console)) == 401
    assert refused_status(ws_url(console), headers={"Cookie": "pick_console=forged"}) == 401
    assert refused_status(ws_url(console), headers={"Authorization": "Bearer not-the-token-at-all"}) == 401
    # The positive control: with the token the same client receives the scene and the controls.
    client = RawClient(ws_url(console, f"?token={TEST_TOKEN}"))
    try:
        assert client.wait_for(lambda c: set(c.types) >= SCENE_TYPES), sorted(set(client.types))
        assert client.read_error is None, client.read_error  # every frame decoded
    finally:
        client.close()


def test_the_internal_port_closes_connections_that_bypass_the_proxy(console: RunningConsole) -> None:
    direct = RawClient(f"ws://127.0.0.1:{console.server.get_port()}/", announce=True)
    try:
        assert direct.closed.wait(10), "a direct connection to viser's internal port stayed open"
        assert direct.close_code == 1008
        assert not SCENE_TYPES & set(direct.types), direct.types
    finally:
        direct.close()
    forged = RawClient(
        f"ws://127.0.0.1:{console.server.get_port()}/", headers={PROXY_SECRET_HEADER: "guess"}, announce=True
    )
    try:
        assert forged.closed.wait(10) and not SCENE_TYPES & set(forged.types)
    finally:
        forged.close()


def test_without_the_token_the_page_is_a_sign_in_form(console: RunningConsole) -> None:
    response = http_get(console, "/")
    body = response.read().decode()
    assert response.status == 200
    assert 'name="token"' in body and "pick-console" in body
    assert "viser" not in body.lower() and len(body) < 5000  # not the client bundle
    assert response.getheader("X-Frame-Options") == "DENY"
    assert http_get(console, "/index.html").status == 401


def test_the_token_url_sets_a_cookie_that_opens_the_console(console: RunningConsole) -> None:
    response = http_get(console, f"/?token={TEST_TOKEN}")
    assert response.status == 303 and response.getheader("Location") == "/"
    cookie = response.getheader("Set-Cookie") or ""
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie and TEST_TOKEN not in cookie
    value = cookie.split(";")[0]
    page = http_get(console, "/", headers={"Cookie": value})
    assert page.status == 200 and len(page.read()) > 100_000  # the viser client
    client = RawClient(ws_url(console), headers={"Cookie": value})
    try:
        assert client.wait_for(lambda c: "GuiButtonMessage" in c.types)
    finally:
        client.close()
    assert refused_status(ws_url(console), headers={"Cookie": value, "Origin": "http://evil.example"}) == 403


def timed_get(console: RunningConsole, path: str, headers: dict[str, str] | None = None) -> tuple[int, float]:
    """(HTTP status, seconds until the answer) of a GET to the console."""
    started = time.monotonic()
    response = http_get(console, path, headers)
    response.read()
    return response.status, time.monotonic() - started


@contextmanager
def sign_in_limits(console: RunningConsole, limits: SignInLimits) -> Iterator[WrongTokenDelays]:
    """The proxy with these sign-in limits (and fresh streaks) for the block."""
    saved = console.proxy.sign_in
    console.proxy.sign_in = WrongTokenDelays(limits)
    try:
        yield console.proxy.sign_in
    finally:
        console.proxy.sign_in = saved


def test_wrong_tokens_never_lock_out_the_operator(console: RunningConsole) -> None:
    """20 wrong tokens from one address (the operator's too: behind a reverse proxy every browser
    has the proxy's address): the right token and an existing cookie are served at once, during
    the flood and after it; the wrong ones are slowed more and more, and every one is recorded."""
    cookie = (http_get(console, f"/?token={TEST_TOKEN}").getheader("Set-Cookie") or "").split(";")[0]
    assert cookie.startswith("pick_console=")
    stats, before = console.proxy.stats, dataclasses.replace(console.proxy.stats)
    with sign_in_limits(console, SignInLimits(first_delay_s=0.02, max_delay_s=2.0)) as delays:
        wrong: list[tuple[int, float]] = []
        guesses = [
            threading.Thread(target=lambda i=i: wrong.append(timed_get(console, f"/?token=wrong-guess-{i:08d}")))
            for i in range(20)
        ]
        for guess in guesses:
            guess.start()
        wait_until(lambda: delays.waiting >= 10, timeout_s=10, what="wrong tokens held back")
        during = [timed_get(console, f"/?token={TEST_TOKEN}"), timed_get(console, "/", headers={"Cookie": cookie})]
        assert delays.waiting > 0, "the wrong tokens were all answered before the right ones were tried"
        for guess in guesses:
            guess.join(30)
        after = [timed_get(console, f"/?token={TEST_TOKEN}"), timed_get(console, "/", headers={"Cookie": cookie})]
        assert delays.streak("127.0.0.1") == 20
    assert [status for status, _ in during] == [303, 200], during
    assert [status for status, _ in after] == [303, 200], after
    assert max(seconds for _, seconds in during + after) < 1.0, (during, after)
    assert sorted(status for status, _ in wrong) == [401] * 20, wrong
    waits = sorted(seconds for _, seconds in wrong)
    assert waits[0] < 0.5 and waits[-1] >= 1.5, waits  # a growing delay, up to the cap
    assert stats.failed_tokens - before.failed_tokens == 20 and stats.turned_away == before.turned_away
    # Every wrong token is in the recording; repeats within a second are folded into one line.
    wait_until(lambda: parse_folded(recorded_events(console), "access: refused a wrong token from 127.0.0.1") >= 20,
               what="the wrong tokens recorded")
    lines = [e for e in recorded_events(console) if e.startswith("access: refused a wrong token from 127.0.0.1")]
    assert len(lines) < 20 and any("more in 1 s" in line for line in lines), lines


def test_wrong_tokens_beyond_the_waiting_room_are_refused_at_once(console: RunningConsole) -> None:
    with sign_in_limits(console, SignInLimits(first_delay_s=2.0, max_delay_s=2.0, max_waiting=3)) as delays:
        wrong: list[tuple[int, float]] = []
        guesses = [
            threading.Thread(target=lambda i=i: wrong.append(timed_get(console, f"/?token=another-guess-{i:08d}")))
            for i in range(8)
        ]
        for guess in guesses:
            guess.start()
        wait_until(lambda: len(wrong) >= 5, timeout_s=10, what="the wrong tokens that found no room")
        assert delays.waiting == 3
        right = timed_get(console, f"/?token={TEST_TOKEN}")  # a valid token never waits for a room
        for guess in guesses:
            guess.join(30)
    assert right[0] == 303 and right[1] < 1.0, right
    refused_at_once = [seconds for status, seconds in wrong if status == 429]
    assert len(refused_at_once) == 5 and max(refused_at_once) < 1.0, wrong
    assert sorted(status for status, _ in wrong) == [401] * 3 + [429] * 5
    wait_until(lambda: any("at once with 429" in e for e in recorded_events(console)), what="the 429s recorded")


@pytest.mark.skipif(OPENSSL is None, reason="needs the openssl command line for a self-signed certificate")
def test_https_serves_the_sign_in_page_and_a_secure_cookie(tmp_path: Path) -> None:
    cert, key = self_signed_certificate(tmp_path)
    with served_console(tmp_path / "tls.rrd", ssl_context=tls_context(cert, key)) as console:
        assert console.url.startswith(f"https://127.0.0.1:{console.port}/?token=")
        trusting = ssl.create_default_context(cafile=str(cert))

        def get(path: str, headers: dict[str, str] | None = None) -> http.client.HTTPResponse:
            connection = http.client.HTTPSConnection("127.0.0.1", console.port, timeout=30, context=trusting)
            connection.request("GET", path, headers=headers or {})
            return connection.getresponse()

        page = get("/")
        body = page.read().decode()
        assert page.status == 200 and 'name="token"' in body and "viser" not in body.lower()
        signed_in = get(f"/?token={TEST_TOKEN}")
        cookie = signed_in.getheader("Set-Cookie") or ""
        assert signed_in.status == 303 and "Secure" in cookie.split("; ") and "HttpOnly" in cookie
        assert get("/", headers={"Cookie": cookie.split(";")[0]}).status == 200
        # The websocket is WSS: the console's page and its scene, encrypted.
        client = RawClient(f"wss://127.0.0.1:{console.port}/?token={TEST_TOKEN}", ssl_context=trusting)
        try:
            assert client.wait_for(lambda c: "GuiButtonMessage" in c.types)
        finally:
            client.close()
        # Plain HTTP to the HTTPS port gets no console (the TLS handshake fails; nothing is served).
        try:
            plain = http_get(console, "/")
            answered: int | None = plain.status
            plain.read()
        except (http.client.HTTPException, OSError):
            answered = None
        assert answered is None or answered >= 400, answered


def test_a_malformed_message_is_dropped_before_viser(console: RunningConsole) -> None:
    client = RawClient(ws_url(console, f"?token={TEST_TOKEN}"))
    try:
        before = console.proxy.stats.dropped_messages
        client.send_raw(b"\x00\x01 not msgpack")
        client.send_raw("a text frame")
        wait_until(lambda: console.proxy.stats.dropped_messages >= before + 2, timeout_s=10, what="drops")
        time.sleep(0.3)
        assert not client.closed.is_set(), "garbage must not cost the client its connection"
    finally:
        client.close()


def test_without_a_token_only_localhost_names_are_served(tmp_path: Path) -> None:
    """--no-token (loopback only): a page that rebinds its own domain to 127.0.0.1 gets nothing."""
    from console.serve import start_console
    from console.session import Session, SessionConfig
    from tests.support.cells import crafted_world

    session = Session(SessionConfig(record_path=tmp_path / "open.rrd"), cell=crafted_world())
    console = start_console(session, host="127.0.0.1", port=0, token=None)
    try:
        assert http_get(console, "/").status == 200  # Host: 127.0.0.1:PORT
        assert http_get(console, "/", headers={"Host": f"localhost:{console.port}"}).status == 200
        assert http_get(console, "/", headers={"Host": f"attacker.example:{console.port}"}).status == 403
        upgrade = {"Host": "attacker.example", "Upgrade": "websocket", "Connection": "Upgrade",
                   "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==", "Sec-WebSocket-Version": "13"}
        assert http_get(console, "/", headers=upgrade).status == 403
        assert refused_status(ws_url(console), headers={"Host": "attacker.example"}) == 400  # two Host headers
        client = RawClient(ws_url(console))
        try:
            assert client.wait_for(lambda c: "GuiButtonMessage" in c.types)
        finally:
            client.close()
    finally:
        console.close()
        session.close()
