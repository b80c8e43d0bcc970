"""The gate: who may do what on one viser server, enforced before viser handles any message.

Every message a browser sends passes through the gate before viser dispatches it (the server's
incoming-message dispatcher is wrapped): a command from an observer never reaches a callback, a
malformed or out-of-range value never reaches viser's own handlers (:mod:`access.screening`),
share-URL and upload requests are refused outright, and a client that floods is throttled
(:mod:`access.limits`). Each refusal is answered with a notification to that client and recorded in
the session's event log (:mod:`access.journal`). Stop is the one command every client may send: it is
the wall e-stop, and it is recorded with who pressed it. The gate gives every command the client and
role it runs for (:func:`access.actor.acting_as`), so each recorded action names them, and it is the
deadman: when the operator's browser goes away the session is told to stop (the arm halts at the next
control step; a running detect or plan is discarded), and that is recorded.

Joining and leaving follow the websocket, not viser's notion of a client. viser counts a browser as
connected only after its first camera message and runs its connect callbacks on a thread pool, so
messages from a new page can be screened before those callbacks run. The gate therefore joins a
client to :class:`~access.control.ControlState` in a callback of the websocket server itself, which
viser awaits before it reads the connection's first message; and it takes the client out when the
websocket closes, whether or not viser ever counted it. A message from a client the gate does not
know (one that already left) is dropped, never judged as an observer's.

The gate hooks private points of viser 1.1.1 (the websocket server's ``_handle_incoming_message``,
its connect / disconnect callbacks and ``_live_connections``, the thread pool's ``submit``, the GUI's
handle tables); :meth:`AccessGate.install` checks they exist and refuses to start otherwise (fail
closed).
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol

import viser
from viser import _messages as vm

from access.actor import acting_as
from access.control import AccessDenied, ControlAction, ControlChange, ControlState
from access.journal import Journal
from access.limits import GateLimits, TokenBucket
from access.panel import ClientPanel
from access.proxy import PROXY_SECRET_HEADER
from access.screening import (
    BLOCKED_MESSAGES,
    SILENT_MESSAGES,
    TRANSFORM_MESSAGES,
    click_message_problem,
    form_message_problem,
    gui_value_problem,
    pose_message_problem,
)

NOTIFY_PERIOD_S = 3.0
"""At most one refusal notification per client this often (a held key would flood the page)."""

_CURRENT = threading.local()
"""The client whose GUI event the calling pool thread is handling (set around each callback by the
gate's hook on viser's thread pool; a thread-local because each pool thread runs one callback at a time)."""


def current_client() -> int | None:
    """The viser client whose GUI event the calling thread is handling (None: not an event)."""
    return getattr(_CURRENT, "client", None)


def _departure_tolerated(client: viser.ClientHandle) -> contextlib.AbstractContextManager[Any]:
    """A client may leave while its panel is being built: writes to its closed connection are then
    expected no-ops, so viser's warning about them is silenced for that build."""
    connection = getattr(client, "_websock_connection", None)
    buffer = connection.get_message_buffer() if connection is not None else None
    sanctioned: Callable[[], contextlib.AbstractContextManager[Any]] | None = getattr(buffer, "sanctioned_dead_writes", None)
    return sanctioned() if sanctioned is not None else contextlib.nullcontext()


class GateInstallError(RuntimeError):
    """This viser version does not offer what the gate hooks: refuse to serve."""


class GatedSession(Protocol):
    """What the gate needs of the session it guards: a log to record in, Stop, and what is running."""

    @property
    def busy(self) -> str | None: ...

    def record_event(self, text: str, level: str = "INFO") -> None: ...

    def stop(self) -> None: ...


class AccessGate:
    """Enforces :class:`ControlState` on one viser server for one session (see the module docstring)."""

    def __init__(
        self,
        session: GatedSession,
        control: ControlState | None = None,
        *,
        limits: GateLimits | None = None,
        proxy_secret: str | None = None,
        peer_of: Callable[[int], str | None] | None = None,
    ) -> None:
        """proxy_secret: when set, a connection must carry it in :data:`PROXY_SECRET_HEADER`
        (it came through the auth proxy) or it is closed before anything is sent to it.
        peer_of(upstream_port): the browser's address behind a proxied connection, for the records."""
        self.session = session
        self.control = control or ControlState()
        self.limits = limits or GateLimits()
        self.proxy_secret = proxy_secret
        self.peer_of = peer_of
        self.journal = Journal(session.record_event)
        self.refusals: Counter[str] = Counter()
        """Refusals by reason, counted here (each is also recorded: see Journal)."""
        self.dropped: Counter[str] = Counter()
        """Messages dropped without a word, by message type (see ``SILENT_MESSAGES``; clients that left)."""
        self.passed = 0
        self._lock = threading.Lock()
        self._folder_lock = threading.Lock()
        self._server: viser.ViserServer | None = None
        self._submit: Callable[..., Any] | None = None
        self._anyone: set[str] = set()
        self._panels: dict[int, ClientPanel] = {}
        self._buckets: dict[tuple[int, str], TokenBucket] = {}
        self._last_notice: dict[int, float] = {}
        self._summary: viser.GuiMarkdownHandle | None = None
        self._folder: viser.GuiFolderHandle | None = None
        self._closed = False
        self._rejected: set[int] = set()  # connections that bypassed the proxy: ignored until they go

    # ------------------------------------------------------------------ setup
    def install(self, server: viser.ViserServer) -> None:
        """Hook the server (before any GUI exists, before any browser connects)."""
        ws = getattr(server, "_websock_server", None)
        executor = getattr(server, "_thread_executor", None)
        dispatch = getattr(ws, "_handle_incoming_message", None)
        needed = (
            ws is not None
            and executor is not None
            and dispatch is not None
            and all(hasattr(ws, name) for name in ("_live_connections", "on_client_connect", "on_client_disconnect"))
            and all(
                hasattr(server.gui, name)
                for name in ("_gui_input_handle_from_uuid", "_command_handle_from_uuid", "_container_handle_from_uuid")
            )
        )
        if not needed:
            raise GateInstallError(
                f"viser {viser.__version__} does not offer the hooks the access gate needs; refusing to serve"
            )
        assert ws is not None and executor is not None and dispatch is not None
        self._server = server

        async def gated(client_id: int, message: Any) -> None:
            if int(client_id) in self._rejected:
                return
            if self._screen(int(client_id), message):
                await dispatch(client_id, message)

        setattr(ws, "_handle_incoming_message", gated)  # noqa: B010 - an instance attribute shadows the method

        submit = executor.submit
        self._submit = submit

        def submit_for_client(fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Any:
            client_id = getattr(args[0], "client_id", None) if args else None
            if client_id is None:
                return submit(fn, *args, **kwargs)

            def run(*a: Any, **k: Any) -> Any:
                _CURRENT.client = int(client_id)
                try:
                    return fn(*a, **k)
                finally:
                    _CURRENT.client = None

            return submit(run, *args, **kwargs)

        setattr(executor, "submit", submit_for_client)  # noqa: B010

        secret = self.proxy_secret

        async def on_websocket_connect(conn: Any) -> None:
            # Awaited by viser before it reads this connection's first message: the client has
            # joined (or been rejected) before any of its messages is screened.
            cid = int(conn.client_id)
            if secret is not None:
                connection = ws._live_connections.get(cid)
                headers = getattr(getattr(connection, "request", None), "headers", None)
                if connection is None or headers is None or headers.get(PROXY_SECRET_HEADER) != secret:
                    self._rejected.add(cid)
                    self.journal.write(f"access: refused a direct connection to the internal port (client {cid})", "WARN")
                    if connection is not None:
                        await connection.close(1008, "connect through the console's address")
                    return
            self._join(cid)

        async def on_websocket_disconnect(conn: Any) -> None:
            cid = int(conn.client_id)
            if cid in self._rejected:
                self._rejected.discard(cid)
                return
            self._leave(cid)

        ws.on_client_connect(on_websocket_connect)
        ws.on_client_disconnect(on_websocket_disconnect)
        server.on_client_connect(self._on_viser_connect)
        server.on_client_disconnect(self._on_viser_disconnect)

    def attach(self, *, anyone: Iterable[Any] = ()) -> None:
        """Add the Control folder (after the console's GUI is built). ``anyone``: the controls (GUI
        handles or commands) every client may use: Stop, and what only changes that client's own view."""
        server = self._require_server()
        self._anyone = {handle._impl.uuid for handle in anyone}
        self._folder = server.gui.add_folder("Control", order=-1000)
        with self._folder:
            self._summary = server.gui.add_markdown("")
        self._redraw()

    def close(self) -> None:
        self._closed = True
        self.journal.close()

    def _require_server(self) -> viser.ViserServer:
        if self._server is None:
            raise RuntimeError("AccessGate.install(server) first")
        return self._server

    # ------------------------------------------------------------------ commands (from the GUI)
    def wrap(self, work: Callable[[], object], command: str = "command") -> Callable[[], object] | None:
        """The operator's command to run (with its actor set), or None when the client that sent it
        may not command now (refused: notified and recorded). Call from the GUI event's thread."""
        client = current_client()
        if client is None:
            self._refuse(None, f"refused {command}: it came from no connected client", "no client")
            return None
        if client != self.control.holder:
            self._refuse(client, self._observer_text(client, command), "observer command")
            return None
        actor = self.control.actor(client)

        def run() -> object:
            with acting_as(actor):
                return work()

        return run

    def refuse_queue_full(self) -> None:
        """The GUI dropped a command because too many were waiting: record it for its client."""
        client = current_client()
        self._refuse(client, f"refused a command from {self.control.label(client)}: too many commands waiting",
                     "queue full")

    def run_now(self, work: Callable[[], object], command: str = "stop") -> None:
        """Run a command every connected client may give (Stop), recorded with who gave it."""
        client = current_client()
        if client is None or not self.control.connected(client):
            self._refuse(client, f"refused {command}: it came from no connected client", "no client")
            return
        with acting_as(self.control.actor(client)):
            work()

    # ------------------------------------------------------------------ control panel
    def control_action(self, client: int, action: ControlAction) -> None:
        """A click in a client's own Control panel."""
        try:
            change = self.control.act(client, action)
        except AccessDenied as exc:
            self._notify(client, "Control", str(exc), force=True)
            self.journal.write(f"control: {self.control.label(client)} tried to {action}: {exc}", "WARN", None)
            return
        self._apply([change])

    def _apply(self, changes: Sequence[ControlChange]) -> None:
        for change in changes:
            self.journal.write(f"control: {change.text}")
            if change.kind == "requested" and change.holder is not None:
                self._notify(change.holder, "Control requested", f"{self.control.label(change.client)} asks for control.",
                             force=True)
            if change.kind == "handed over":
                self._notify(change.client, "Control", "You are the operator now.", force=True)
        self._redraw()

    def _redraw(self) -> None:
        if self._closed:
            return
        control = self.control
        if self._summary is not None:
            holder = control.holder
            observers = [c for c in control.clients if c != holder]
            self._summary.content = (
                f"Operator: **{control.label(holder)}** · observers: {len(observers)}"
                + (f" · asking: {', '.join(control.label(c) for c in control.requests)}" if control.requests else "")
            )
        with self._lock:
            panels = list(self._panels.values())
        for panel in panels:
            try:
                panel.draw(control)
            except Exception:  # a client that just left: its panel goes with it
                continue

    # ------------------------------------------------------------------ joining and leaving
    def _join(self, cid: int) -> None:
        """A websocket opened (on the event loop, before its first message is read)."""
        label = f"client {cid}"
        peer = self._peer(cid)
        if peer:
            label += f" from {peer}"
        self._apply(self.control.join(cid, label))

    def _leave(self, cid: int) -> None:
        """A websocket closed (on the event loop)."""
        with self._lock:
            self._last_notice.pop(cid, None)
            for key in [k for k in self._buckets if k[0] == cid]:
                del self._buckets[key]
        if self.control.holder != cid:
            self._remove(cid)
            return
        # The deadman: Stop first, then the client leaves (so "gone from the clients" implies "Stop
        # sent"). On the pool: the session may wait on its lock or the disk.
        try:
            assert self._submit is not None
            self._submit(self._operator_left, cid)
        except RuntimeError:  # the pool is shut down (the server is stopping): stop here and now
            self._operator_left(cid)

    def _operator_left(self, cid: int) -> None:
        label = self.control.label(cid)
        busy = self.session.busy
        with acting_as(f"deadman: {label} (operator) disconnected"):
            self.session.stop()
        if busy is not None:
            self.journal.write(f"deadman: the operator {label} disconnected during {busy}; Stop sent", "WARN")
        self._remove(cid)

    def _remove(self, cid: int) -> None:
        changes = self.control.leave(cid)
        with self._lock:  # after leave(): a panel being built for this client is not kept (see _on_viser_connect)
            self._panels.pop(cid, None)
        self._apply(changes)

    def _on_viser_connect(self, client: viser.ClientHandle) -> None:
        """viser counts the client as connected (its first camera message): build its Control panel."""
        cid = client.client_id
        if cid in self._rejected or not self.control.connected(cid):
            return
        self._screen_client_scope(client)
        if self._folder is None:
            return
        with self._folder_lock, self._folder:  # one `with` on a folder at a time (connects run in parallel)
            if not self._open(cid):
                return  # it left while this callback waited its turn
            with _departure_tolerated(client):
                panel = ClientPanel(client, self.control_action)
        with self._lock:
            if not self.control.connected(cid):
                return  # it left while the panel was built
            self._panels[cid] = panel
        self._redraw()

    def _on_viser_disconnect(self, client: viser.ClientHandle) -> None:
        with self._lock:
            self._panels.pop(client.client_id, None)

    def _open(self, client_id: int) -> bool:
        """The client has joined and its websocket is still open (viser forgets it the moment it closes)."""
        live = getattr(getattr(self._server, "_websock_server", None), "_live_connections", {})
        return self.control.connected(client_id) and client_id in live

    def _peer(self, client_id: int) -> str | None:
        server = self._server
        connection = getattr(getattr(server, "_websock_server", None), "_live_connections", {}).get(client_id)
        address = getattr(connection, "remote_address", None)
        if not address:
            return None
        if self.peer_of is not None:
            peer = self.peer_of(int(address[1]))
            if peer:
                return peer
        return str(address[0])

    # ------------------------------------------------------------------ screening
    def _screen(self, client: int, message: Any) -> bool:
        """True: let viser dispatch ``message``. False: refused (notified and recorded) or dropped."""
        kind = type(message)
        if not self.control.connected(client):
            self.dropped["from a client that left"] += 1  # its messages still in flight: it is gone
            return False
        if kind is vm.ViewerCameraMessage:
            return True  # the client's own viewpoint
        if kind in SILENT_MESSAGES:
            self.dropped[kind.__name__] += 1
            return False
        blocked = BLOCKED_MESSAGES.get(kind)
        if blocked is not None:
            self._refuse(client, f"refused {kind.__name__} from {self.control.label(client)}: {blocked}", kind.__name__)
            return False
        if kind is vm.GuiUpdateMessage:
            return self._screen_gui(client, message)
        if kind is vm.GuiFormSubmitMessage:
            return self._screen_form(client, message)
        if kind in TRANSFORM_MESSAGES:
            return self._screen_command(client, message, "gizmo", pose_message_problem(message), "poses")
        if kind is vm.CommandTriggerMessage:
            return self._screen_shortcut(client, message)
        if kind is vm.SceneNodeClickMessage:
            return self._screen_command(client, message, "scene click", click_message_problem(message), "inputs")
        self._refuse(client, f"refused an unexpected {kind.__name__} from {self.control.label(client)}", kind.__name__)
        return False

    def _screen_gui(self, client: int, message: Any) -> bool:
        server = self._require_server()
        uuid = message.uuid
        handle = server.gui._gui_input_handle_from_uuid.get(uuid) if isinstance(uuid, str) else None
        if handle is None:
            return isinstance(uuid, str)  # not a shared control (a client's own panel, or gone): viser ignores it
        label = getattr(handle, "label", None) or type(handle).__name__
        problem = gui_value_problem(handle, message.updates)
        if problem is not None:
            self._refuse(client, f"refused input to '{label}' from {self.control.label(client)}: {problem}", f"bad {label}")
            self._restore(client, handle)
            return False
        if uuid in self._anyone:
            return self._throttle(client, "inputs", label)
        if client != self.control.holder:
            self._refuse(client, self._observer_text(client, f"'{label}'"), f"observer {label}")
            self._restore(client, handle)
            return False
        return self._throttle(client, "inputs", label)

    def _screen_form(self, client: int, message: Any) -> bool:
        """Enter in a form (the query box): a command like a button, for the operator only."""
        problem = form_message_problem(message)
        if problem is not None:
            self._refuse(client, f"refused a form submit from {self.control.label(client)}: {problem}", "bad form")
            return False
        handle = self._require_server().gui._container_handle_from_uuid.get(message.uuid)
        if not isinstance(handle, viser.GuiFormHandle):
            return True  # no such form (gone, or a client's own): viser ignores it
        if client != self.control.holder:
            self._refuse(client, self._observer_text(client, "Enter in the form"), "observer form")
            return False
        return self._throttle(client, "inputs", "form submit")

    def _screen_shortcut(self, client: int, message: Any) -> bool:
        """A command-palette command (a hotkey): like a button."""
        server = self._require_server()
        uuid = message.uuid
        handle = server.gui._command_handle_from_uuid.get(uuid) if isinstance(uuid, str) else None
        if handle is None:
            return isinstance(uuid, str)  # a client's own command, or gone: viser ignores it
        label = getattr(getattr(handle._impl, "props", None), "label", None) or "command"
        if uuid in self._anyone:
            return self._throttle(client, "inputs", label)
        if client != self.control.holder:
            self._refuse(client, self._observer_text(client, f"'{label}'"), f"observer {label}")
            return False
        return self._throttle(client, "inputs", label)

    def _screen_command(self, client: int, message: Any, what: str, problem: str | None, bucket: str) -> bool:
        if problem is not None:
            self._refuse(client, f"refused {what} from {self.control.label(client)}: {problem}", f"bad {what}")
            return False
        if client != self.control.holder:
            self._refuse(client, self._observer_text(client, what), f"observer {what}")
            return False
        return self._throttle(client, bucket, what)

    def _screen_client_scope(self, client: viser.ClientHandle) -> None:
        """The client's own panel is dispatched by its connection: screen the shape of what it gets."""
        connection = getattr(client, "_websock_connection", None)
        dispatch = getattr(connection, "_handle_incoming_message", None)
        if connection is None or dispatch is None:
            return
        cid = client.client_id

        async def screened(client_id: int, message: Any) -> None:
            if type(message) is vm.GuiUpdateMessage:
                handle = client.gui._gui_input_handle_from_uuid.get(message.uuid) if isinstance(message.uuid, str) else None
                if handle is not None:
                    problem = gui_value_problem(handle, message.updates)
                    if problem is not None:
                        self._refuse(cid, f"refused input to the Control panel from {self.control.label(cid)}: {problem}",
                                     "bad control input")
                        return
                    if not self._throttle(cid, "inputs", "Control panel"):
                        return
            elif type(message) in BLOCKED_MESSAGES or type(message) in SILENT_MESSAGES:
                return  # refused (and recorded) or dropped by the server-level screen
            await dispatch(client_id, message)

        setattr(connection, "_handle_incoming_message", screened)  # noqa: B010

    def _throttle(self, client: int, bucket: str, what: str) -> bool:
        key = (client, bucket)
        with self._lock:
            limiter = self._buckets.get(key)
            if limiter is None:
                rate, burst = (
                    (self.limits.poses_per_s, self.limits.poses_burst)
                    if bucket == "poses"
                    else (self.limits.inputs_per_s, self.limits.inputs_burst)
                )
                limiter = self._buckets[key] = TokenBucket(rate, burst)
            allowed = limiter.allow()
        if allowed:
            self.passed += 1
            return True
        self._refuse(client, f"refused {what} from {self.control.label(client)}: too many messages per second",
                     f"flood {bucket}")
        return False

    def _observer_text(self, client: int, what: str) -> str:
        return (
            f"refused {what} from {self.control.actor(client)}: only the operator "
            f"({self.control.label(self.control.holder)}) can command; ask for control first"
        )

    def _refuse(self, client: int | None, text: str, reason: str) -> None:
        self.refusals[reason] += 1
        self.journal.write("access: " + text, "WARN", fold_key=f"{client}:{reason}")
        if client is not None:
            body = text.split(": ", 1)[-1]
            self._notify(client, "Refused", body[:1].upper() + body[1:] + ".")

    def _notify(self, client: int, title: str, body: str, *, force: bool = False) -> None:
        now = time.monotonic()
        with self._lock:
            if not force and now - self._last_notice.get(client, -math.inf) < NOTIFY_PERIOD_S:
                return
            self._last_notice[client] = now
        server = self._server
        handle = server.get_clients().get(client) if server is not None else None
        if handle is None:
            return
        try:
            handle.add_notification(title, body, auto_close_seconds=5.0, color="yellow" if title == "Refused" else "blue")
        except Exception:  # the client left meanwhile
            return

    def _restore(self, client: int, handle: Any) -> None:
        """Put the refused control back to the shared value in that client's page."""
        if isinstance(handle, viser.GuiButtonHandle):
            return
        server = self._server
        target = server.get_clients().get(client) if server is not None else None
        connection = getattr(target, "_websock_connection", None)
        if connection is None:
            return
        try:
            connection.queue_message(vm.GuiUpdateMessage(handle._impl.uuid, {"value": handle.value}))
        except Exception:
            return
