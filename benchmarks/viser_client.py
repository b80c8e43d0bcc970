"""A raw viser websocket client for tests and benchmarks: what a browser tab sends, without a browser.

It speaks viser 1.1.1's wire format (binary msgpack messages in, zstd-compressed windows out), so
tests and the fuzz / soak benchmarks can send any message a browser could (or a hostile one could)
and see what the server sends back. Only ever connects to loopback (ws:// or wss://).
"""

from __future__ import annotations

import contextlib
import ssl
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec
import viser
import websockets
import websockets.sync.client
import zstandard
from viser import _messages as vm

OPEN_TIMEOUT_S = 30.0
"""How long the websocket handshake may take: the console builds its panels and scene for a client
before it answers, which on two loaded cores has taken longer than ten seconds."""
SUBPROTOCOL = f"viser-v{viser.__version__}"


def decode_window(raw: bytes) -> list[dict[str, Any]]:
    """The messages of one server -> client websocket frame (see viser.infra._message_producer)."""
    size = int.from_bytes(raw[:8], "little")
    compressed = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + compressed], max_output_size=size)
    return list(msgspec.msgpack.decode(inner)["messages"])


def encode(message: vm.Message) -> bytes:
    """A client -> server message as a browser sends it."""
    return msgspec.msgpack.encode(message.as_serializable_dict())


def camera_message() -> vm.ViewerCameraMessage:
    """The first message a browser sends: its viewpoint (viser counts a client as connected after it)."""
    return vm.ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0),
        position=(1.0, 1.0, 1.0),
        fov=1.0,
        near=0.01,
        far=100.0,
        image_height=480,
        image_width=640,
        look_at=(0.0, 0.0, 0.0),
        up_direction=(0.0, 0.0, 1.0),
    )


class RawClient:
    """One websocket to ``url`` (ws://127.0.0.1:PORT/...), reading frames on a thread.

    ``types`` lists the type of every message received, in order; ``closed`` is set when the
    server closed the connection (``close_code`` says how).
    """

    def __init__(
        self,
        url: str,
        *,
        headers: dict[str, str] | None = None,
        announce: bool = True,
        ssl_context: ssl.SSLContext | None = None,
    ) -> None:
        """ssl_context: for a wss:// URL, the context that trusts the server's certificate."""
        loopback = tuple(f"{scheme}://{host}:" for scheme in ("ws", "wss") for host in ("127.0.0.1", "[::1]", "localhost"))
        assert url.startswith(loopback), "tests and benchmarks talk to loopback only"
        self.url = url
        self.connection = websockets.sync.client.connect(
            url, subprotocols=[websockets.Subprotocol(SUBPROTOCOL)], additional_headers=headers,
            max_size=None, open_timeout=OPEN_TIMEOUT_S, compression=None, ssl=ssl_context,
        )
        self.types: list[str] = []
        self.messages: list[dict[str, Any]] = []
        self.closed = threading.Event()
        self.close_code: int | None = None
        self.read_error: Exception | None = None
        """What ended the reader other than the socket closing (a frame it could not decode, ...)."""
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, name="raw-viser-client", daemon=True)
        self._reader.start()
        if announce:  # a connection refused at once says so in ``closed`` and ``close_code``
            with contextlib.suppress(websockets.exceptions.ConnectionClosed):
                self.send(camera_message())

    def _read(self) -> None:
        try:
            for raw in self.connection:
                if isinstance(raw, bytes):
                    messages = decode_window(raw)
                    with self._lock:
                        self.messages.extend(messages)
                        self.types.extend(str(m.get("type")) for m in messages)
        except websockets.exceptions.ConnectionClosed as exc:
            self.close_code = exc.rcvd.code if exc.rcvd is not None else None
        except Exception as exc:  # kept for the test to see, not swallowed
            self.read_error = exc
        finally:
            if self.close_code is None and self.connection.close_code is not None:
                self.close_code = self.connection.close_code
            self.closed.set()

    def send(self, message: vm.Message) -> None:
        self.connection.send(encode(message))

    def send_raw(self, data: bytes | str) -> None:
        self.connection.send(data)

    def click(self, uuid: str) -> None:
        self.send(vm.GuiUpdateMessage(uuid, {"value": True}))

    def set_value(self, uuid: str, value: Any) -> None:
        self.send(vm.GuiUpdateMessage(uuid, {"value": value}))

    def wait_for(self, condition: Callable[[RawClient], bool], timeout_s: float = 20.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition(self):
                return True
            time.sleep(0.05)
        return condition(self)

    def close(self) -> None:
        try:
            self.connection.close()
        finally:
            self._reader.join(5)


def uuid_of(handle: Any) -> str:
    """A viser GUI handle's id (what a browser names it by)."""
    return str(handle._impl.uuid)
