"""The front door: without the token a client gets a sign-in page and no scene; with it, the console.

A raw websocket client (what a browser's page would open, or a script) proves the point at the
wire: refused in the handshake, not one viser message. All traffic stays on 127.0.0.1.
"""

from __future__ import annotations

import http.client
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest
import websockets
import websockets.sync.client

from console.access import PROXY_SECRET_HEADER
from console.network import RunningConsole
from tests.support.served import TEST_TOKEN, recorded_events, served_console, wait_until
from tests.support.viser_client import SUBPROTOCOL, RawClient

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


def test_wrong_tokens_are_rate_limited_and_recorded(tmp_path: Path) -> None:
    with served_console(tmp_path / "limited.rrd") as console:
        console.proxy.limiter.lockout_s = 30.0
        statuses = []
        for attempt in range(7):
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{console.port}/?token=wrong-guess-{attempt:08d}", timeout=10)
                statuses.append(200)
            except urllib.error.HTTPError as exc:
                statuses.append(exc.code)
        assert statuses[:5] == [401] * 5 and statuses[5:] == [429, 429], statuses
        # Locked out means locked out: even the right token waits.
        assert refused_status(ws_url(console, f"?token={TEST_TOKEN}")) == 429
        wait_until(lambda: sum(e.startswith("access: wrong token") for e in recorded_events(console)) == 5,
                   what="the failures recorded")
        events = recorded_events(console)
        assert any("locked out" in e for e in events), events
        assert console.proxy.stats.failed_tokens == 5 and console.proxy.stats.lockouts == 1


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
    from console.network import start_console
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
