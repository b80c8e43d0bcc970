"""Who may drive the arm: one operator holds control, every other client observes.

Two parts:

- :class:`ControlState`, the rule (pure, thread-safe, no viser): the first client to arrive while
  nobody holds control takes it; any other client is an observer who sees everything and may ask
  for control. Control passes only when the holder releases it (to the first client that asked, if
  any), confirms a handover, or disconnects (then to the first that asked, else nobody: any client
  may then take it).
- :class:`AccessGate`, the enforcement on one viser server. Every message a browser sends passes
  through the gate before viser dispatches it (the server's incoming-message dispatcher is wrapped):
  a command from an observer never reaches a callback, a malformed or out-of-range value never
  reaches viser's own handlers (which assert or raise on them), share-URL and upload requests are
  refused outright, and a client that floods is throttled. Each refusal is answered with a
  notification to that client and recorded in the session's event log (repeats within a second
  are counted and recorded as one line). Stop is the one command every client may send: it is the
  wall e-stop, and it is recorded with who pressed it. The gate also gives every command the
  client and role it runs for (``console.guards.acting_as``), so each recorded action names them,
  checks it again when the command runs, and is the deadman: when the operator's browser goes away
  the session is told to stop at once (the arm halts at the next control step; a running detect or
  plan is discarded), and that is recorded.

The gate hooks three private points of viser 1.1.1 (the websocket server's ``_handle_incoming_message``,
its thread pool's ``submit``, the per-connection request headers); :meth:`AccessGate.install` checks
they exist and refuses to start otherwise (fail closed).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import viser
from viser import _messages as vm

from console.guards import acting_as

if TYPE_CHECKING:
    from console.gui.app import ConsoleGui
    from console.session import Session

Role = Literal["operator", "observer"]

PROXY_SECRET_HEADER = "X-Pick-Console-Proxy"
"""The header the auth proxy adds to its upstream connections; the gate closes any connection to
viser's internal port that lacks it (another local user bypassing the proxy)."""
MAX_TEXT_CHARS = 2000
MAX_NUMBER = 1e9
MAX_POSITION_M = 10.0
NOTIFY_PERIOD_S = 3.0
"""At most one refusal notification per client this often (a held key would flood the page)."""
AGGREGATE_WINDOW_S = 1.0
"""Identical refusals from one client within this window are recorded as one line with a count."""

BLOCKED_MESSAGES: dict[type, str] = {
    vm.ShareUrlRequest: "sharing the console through a public tunnel is disabled",
    vm.ShareUrlDisconnect: "sharing the console through a public tunnel is disabled",
    vm.FileTransferStartUpload: "uploads are disabled",
    vm.FileTransferPart: "uploads are disabled",
    vm.GuiButtonHoldMessage: "held buttons are not used here",
    vm.GuiFormSubmitMessage: "forms are not used here",
    vm.GuiFormDirtyMessage: "forms are not used here",
    vm.SceneNodeDragMessage: "dragging scene nodes is not used here",
    vm.ScenePointerMessage: "scene pointer events are not used here",
}
"""Client messages viser would act on but this console never uses."""

_TRANSFORM_MESSAGES = (
    vm.TransformControlsUpdateMessage,
    vm.TransformControlsDragStartMessage,
    vm.TransformControlsDragEndMessage,
)


class AccessDenied(Exception):
    """A control request that the rule refuses; the message says why."""


class GateInstallError(RuntimeError):
    """This viser version does not offer what the gate hooks: refuse to serve."""


@dataclass(frozen=True)
class ControlChange:
    """One change of who holds control. text: what to record and show."""

    kind: Literal["joined", "left", "took", "requested", "released", "handed over", "kept"]
    client: int
    holder: int | None
    previous: int | None
    text: str


class ControlState:
    """Who holds control among the connected clients (see the module docstring)."""

    def __init__(self) -> None:
        self._lock = threading.RLock()
        self._labels: dict[int, str] = {}
        self._holder: int | None = None
        self._requests: list[int] = []

    # -- reading
    @property
    def holder(self) -> int | None:
        return self._holder

    @property
    def requests(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(self._requests)

    @property
    def clients(self) -> tuple[int, ...]:
        with self._lock:
            return tuple(self._labels)

    def role(self, client: int) -> Role:
        return "operator" if client == self._holder else "observer"

    def label(self, client: int | None) -> str:
        if client is None:
            return "nobody"
        with self._lock:
            return self._labels.get(client, f"client {client}")

    def actor(self, client: int) -> str:
        """How a recorded action names its client: "client 3 from 10.0.0.5, operator"."""
        return f"{self.label(client)}, {self.role(client)}"

    def connected(self, client: int) -> bool:
        return client in self._labels

    # -- changes
    def join(self, client: int, label: str | None = None) -> list[ControlChange]:
        with self._lock:
            self._labels[client] = label or f"client {client}"
            changes = [ControlChange("joined", client, self._holder, self._holder, f"{self.label(client)} connected")]
            if self._holder is None:
                changes.append(self._give(client, "took", f"{self.label(client)} took control (nobody held it)"))
            return changes

    def leave(self, client: int) -> list[ControlChange]:
        with self._lock:
            if client not in self._labels:
                return []
            label = self.label(client)
            if client in self._requests:
                self._requests.remove(client)
            changes = [ControlChange("left", client, self._holder, self._holder, f"{label} disconnected")]
            if self._holder == client:
                self._holder = None
                if self._requests:
                    nxt = self._requests.pop(0)
                    changes.append(
                        self._give(nxt, "handed over", f"control passed from {label} (disconnected) to {self.label(nxt)}")
                    )
                else:
                    changes.append(ControlChange("released", client, None, client, f"control is free ({label} left)"))
            del self._labels[client]
            return changes

    def take(self, client: int) -> ControlChange:
        """Take control when nobody holds it."""
        with self._lock:
            self._require(client)
            if self._holder == client:
                raise AccessDenied("You already hold control.")
            if self._holder is not None:
                raise AccessDenied(f"{self.label(self._holder)} holds control: ask for it instead.")
            return self._give(client, "took", f"{self.label(client)} took control")

    def request(self, client: int) -> ControlChange:
        """Ask the holder for control (takes it at once when nobody holds it)."""
        with self._lock:
            self._require(client)
            if self._holder is None:
                return self.take(client)
            if self._holder == client:
                raise AccessDenied("You already hold control.")
            if client in self._requests:
                raise AccessDenied("You have already asked; waiting for the operator to answer.")
            self._requests.append(client)
            return ControlChange(
                "requested", client, self._holder, self._holder,
                f"{self.label(client)} asked {self.label(self._holder)} for control",
            )

    def release(self, client: int) -> ControlChange:
        """The holder gives control up: to the first client that asked, else to nobody."""
        with self._lock:
            self._require_holder(client)
            label = self.label(client)
            self._holder = None
            if self._requests:
                nxt = self._requests.pop(0)
                return self._give(nxt, "handed over", f"{label} released control to {self.label(nxt)}")
            return ControlChange("released", client, None, client, f"{label} released control; it is free")

    def hand_over(self, client: int, to: int) -> ControlChange:
        """The holder confirms a request: ``to`` holds control from now on."""
        with self._lock:
            self._require_holder(client)
            if to not in self._requests:
                raise AccessDenied(f"{self.label(to)} has not asked for control.")
            self._requests.remove(to)
            return self._give(to, "handed over", f"{self.label(client)} handed control over to {self.label(to)}")

    def keep(self, client: int, requester: int) -> ControlChange:
        """The holder turns a request down."""
        with self._lock:
            self._require_holder(client)
            if requester not in self._requests:
                raise AccessDenied(f"{self.label(requester)} has not asked for control.")
            self._requests.remove(requester)
            return ControlChange(
                "kept", requester, client, client, f"{self.label(client)} kept control (asked by {self.label(requester)})"
            )

    def _give(self, client: int, kind: Literal["took", "handed over"], text: str) -> ControlChange:
        previous, self._holder = self._holder, client
        if client in self._requests:
            self._requests.remove(client)
        return ControlChange(kind, client, client, previous, text)

    def _require(self, client: int) -> None:
        if client not in self._labels:
            raise AccessDenied(f"client {client} is not connected.")

    def _require_holder(self, client: int) -> None:
        self._require(client)
        if self._holder != client:
            raise AccessDenied("Only the operator who holds control can do that.")


# --------------------------------------------------------------------------------------- limits
class TokenBucket:
    """``rate`` events per second with bursts up to ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = float(rate), float(burst)
        self._tokens, self._stamp = float(burst), time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._stamp) * self.rate)
        self._stamp = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


@dataclass(frozen=True)
class GateLimits:
    """Per client: GUI inputs (clicks, choices, typing) and gizmo poses per second, with bursts."""

    inputs_per_s: float = 20.0
    inputs_burst: float = 40.0
    poses_per_s: float = 120.0
    poses_burst: float = 240.0


# --------------------------------------------------------------------------------------- checks
def _finite_numbers(values: object, length: int) -> bool:
    if not isinstance(values, (list, tuple)) or len(values) != length:
        return False
    return all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and abs(v) <= MAX_NUMBER
        for v in values
    )


def gui_value_problem(handle: Any, updates: object) -> str | None:
    """Why a GuiUpdateMessage from a browser may not be applied to ``handle`` (None: fine).

    A browser only ever sends ``{"value": ...}``; the value must have the control's type, be finite
    and within its bounds, and a dropdown's value must be one of its options.
    """
    if not isinstance(updates, dict) or set(updates) != {"value"}:
        keys = sorted(map(str, updates)) if isinstance(updates, dict) else type(updates).__name__
        return f"unexpected update of {keys}"
    value = updates["value"]
    if type(handle).__name__ == "GuiProgressBarHandle":  # an output that happens to hold a value
        return "a progress bar is not an input"
    if isinstance(handle, viser.GuiButtonHandle):
        return None if value is True or value is False else "a button press must be true or false"
    current = handle.value
    if isinstance(current, bool):
        return None if isinstance(value, bool) else "a checkbox takes true or false"
    if isinstance(current, str):
        if not isinstance(value, str):
            return "this control takes text"
        if len(value) > MAX_TEXT_CHARS:
            return f"text longer than {MAX_TEXT_CHARS} characters"
        if isinstance(handle, viser.GuiDropdownHandle) and value not in handle.options:
            return "not one of the dropdown's options"
        return None
    if isinstance(current, (int, float)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return "this control takes a finite number"
        if abs(value) > MAX_NUMBER:
            return "number out of range"
        low, high = getattr(handle, "min", None), getattr(handle, "max", None)
        if (low is not None and value < low) or (high is not None and value > high):
            return f"number outside [{low}, {high}]"
        if isinstance(current, int) and float(value) != int(value):
            return "this control takes a whole number"
        return None
    if isinstance(current, tuple):
        return None if _finite_numbers(value, len(current)) else f"this control takes {len(current)} finite numbers"
    return f"{type(handle).__name__} does not take input here"


def pose_message_problem(message: Any) -> str | None:
    """Why a gizmo pose from a browser is not a pose (None: fine)."""
    if not isinstance(message, vm.TransformControlsUpdateMessage):
        return None
    if not _finite_numbers(message.wxyz, 4) or not _finite_numbers(message.position, 3):
        return "the gizmo pose is not finite"
    norm = math.sqrt(sum(float(v) ** 2 for v in message.wxyz))
    if not 0.5 <= norm <= 1.5:
        return f"the gizmo rotation is not a unit quaternion (norm {norm:.3g})"
    if math.sqrt(sum(float(v) ** 2 for v in message.position)) > MAX_POSITION_M:
        return f"the gizmo is more than {MAX_POSITION_M:g} m away"
    return None


def click_message_problem(message: Any) -> str | None:
    if not _finite_numbers(message.ray_origin, 3) or not _finite_numbers(message.ray_direction, 3):
        return "the click ray is not finite"
    if sum(float(v) ** 2 for v in message.ray_direction) < 1e-12:
        return "the click ray has no direction"
    if message.instance_index is not None and (
        isinstance(message.instance_index, bool) or not isinstance(message.instance_index, int)
    ):
        return "bad instance index"
    return None


# --------------------------------------------------------------------------------------- journal
@dataclass
class _Pending:
    first: float
    count: int
    text: str
    level: str


class Journal:
    """Writes access events to the session's event log on a thread of its own (the websocket loop
    must never wait on the disk), folding repeats of one refusal within a second into one line."""

    def __init__(self, record: Callable[[str, str], None]) -> None:
        self._record = record
        self._queue: queue.Queue[tuple[str, str, str | None] | threading.Event | None] = queue.Queue()
        self._pending: dict[str, _Pending] = {}
        self.recorded_lines = 0
        self.recorded_refusals = 0
        self.written_refusals = 0
        self._count_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="access-journal", daemon=True)
        self._thread.start()

    def write(self, text: str, level: str = "INFO", fold_key: str | None = None) -> None:
        """Record ``text``; with ``fold_key`` it is a refusal, and repeats of the key within
        :data:`AGGREGATE_WINDOW_S` fold into one line ending "(xN more in 1 s)"."""
        if fold_key is not None:
            with self._count_lock:
                self.written_refusals += 1
        self._queue.put((text, level, fold_key))

    def _emit(self, text: str, level: str, refusals: int) -> None:
        try:
            self._record(text, level)
        except Exception:  # the recording's own failure is reported by the recorder
            return
        self.recorded_lines += 1
        self.recorded_refusals += refusals

    def _flush_pending(self, everything: bool = False) -> None:
        now = time.monotonic()
        for key in list(self._pending):
            pending = self._pending[key]
            if everything or now - pending.first >= AGGREGATE_WINDOW_S:
                del self._pending[key]
                if pending.count:
                    self._emit(f"{pending.text} (x{pending.count} more in {AGGREGATE_WINDOW_S:g} s)", pending.level,
                               pending.count)

    def _run(self) -> None:
        while True:
            try:
                item = self._queue.get(timeout=AGGREGATE_WINDOW_S / 2)
            except queue.Empty:
                self._flush_pending()
                continue
            if item is None:
                self._flush_pending(everything=True)
                return
            if isinstance(item, threading.Event):
                self._flush_pending(everything=True)
                item.set()
                continue
            text, level, key = item
            if key is None:
                self._emit(text, level, 0)
            elif key in self._pending:
                self._pending[key].count += 1
            else:
                self._pending[key] = _Pending(time.monotonic(), 0, text, level)
                self._emit(text, level, 1)
            self._flush_pending()

    def sync(self, timeout_s: float = 10.0) -> bool:
        """Wait until everything written so far is recorded (folded repeats included)."""
        done = threading.Event()
        self._queue.put(done)
        return done.wait(timeout_s)

    def close(self, timeout_s: float = 10.0) -> None:
        self._queue.put(None)
        self._thread.join(timeout_s)


# --------------------------------------------------------------------------------------- the gate
_CURRENT = threading.local()


def current_client() -> int | None:
    """The viser client whose GUI event the calling thread is handling (None: not an event)."""
    return getattr(_CURRENT, "client", None)


class _ClientPanel:
    """One client's own controls in the Control folder (only that client sees them)."""

    def __init__(self, gate: AccessGate, client: viser.ClientHandle) -> None:
        self.client = client
        gui = client.gui
        self.role = gui.add_markdown("")
        self.take = gui.add_button("Take control", icon=viser.Icon.HAND_GRAB)
        self.request = gui.add_button("Request control", icon=viser.Icon.HAND_FINGER)
        self.release = gui.add_button("Release control", icon=viser.Icon.HAND_OFF)
        self.hand_over = gui.add_button("Hand over control", color="green")
        self.keep = gui.add_button("Keep control")
        cid = client.client_id
        self.take.on_click(lambda _: gate.control_action(cid, "take"))
        self.request.on_click(lambda _: gate.control_action(cid, "request"))
        self.release.on_click(lambda _: gate.control_action(cid, "release"))
        self.hand_over.on_click(lambda _: gate.control_action(cid, "hand over"))
        self.keep.on_click(lambda _: gate.control_action(cid, "keep"))

    def draw(self, control: ControlState) -> None:
        cid = self.client.client_id
        holder, requests = control.holder, control.requests
        is_holder = holder == cid
        if is_holder:
            text = "**You are the operator**: your commands drive the arm."
            if requests:
                text += f" {control.label(requests[0])} asks for control."
        elif holder is None:
            text = "**Observing.** Nobody holds control: take it to drive the arm."
        elif cid in requests:
            text = f"**Observing.** You asked {control.label(holder)} for control; waiting for an answer."
        else:
            text = f"**Observing**: {control.label(holder)} drives the arm. Stop works for everyone."
        self.role.content = text
        self.take.visible = holder is None
        self.request.visible = holder is not None and not is_holder and cid not in requests
        self.release.visible = is_holder
        self.hand_over.visible = is_holder and bool(requests)
        self.keep.visible = is_holder and bool(requests)
        if is_holder and requests:
            self.hand_over.label = f"Hand over to {control.label(requests[0])}"


class AccessGate:
    """Enforces :class:`ControlState` on one viser server for one session (see the module docstring)."""

    def __init__(
        self,
        session: Session,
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
        self.passed = 0
        self._lock = threading.Lock()
        self._folder_lock = threading.Lock()
        self._server: viser.ViserServer | None = None
        self._anyone: set[str] = set()
        self._panels: dict[int, _ClientPanel] = {}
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
        if ws is None or executor is None or dispatch is None or not hasattr(ws, "_live_connections"):
            raise GateInstallError(
                f"viser {viser.__version__} does not offer the hooks the access gate needs; refusing to serve"
            )
        self._server = server

        async def gated(client_id: int, message: Any) -> None:
            if int(client_id) in self._rejected:
                return
            if self._screen(int(client_id), message):
                await dispatch(client_id, message)

        setattr(ws, "_handle_incoming_message", gated)  # noqa: B010 - an instance attribute shadows the method

        submit = executor.submit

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

        if self.proxy_secret is not None:
            secret = self.proxy_secret

            async def check_proxied(conn: Any) -> None:
                connection = ws._live_connections.get(conn.client_id)
                headers = getattr(getattr(connection, "request", None), "headers", None)
                if connection is None or headers is None or headers.get(PROXY_SECRET_HEADER) != secret:
                    self._rejected.add(int(conn.client_id))
                    self.journal.write(
                        f"access: refused a direct connection to the internal port (client {conn.client_id})", "WARN"
                    )
                    if connection is not None:
                        await connection.close(1008, "connect through the console's address")

            ws.on_client_connect(check_proxied)

        server.on_client_connect(self._on_connect)
        server.on_client_disconnect(self._on_disconnect)

    def attach(self, gui: ConsoleGui, *, anyone: Iterable[Any] = ()) -> None:
        """Bind to the console's GUI: ``anyone`` are the controls (GUI handles or commands) every
        client may use: Stop, and what only changes that client's own view."""
        server = self._require_server()
        self._anyone = {handle._impl.uuid for handle in anyone}
        self._folder = server.gui.add_folder("Control", order=-1000)
        with self._folder:
            self._summary = server.gui.add_markdown("")
        self._redraw()
        del gui  # the GUI is reached through its commands, which call wrap() / run_now()

    def close(self) -> None:
        self._closed = True
        self.journal.close()

    def _require_server(self) -> viser.ViserServer:
        if self._server is None:
            raise RuntimeError("AccessGate.install(server) first")
        return self._server

    # ------------------------------------------------------------------ commands (from ConsoleGui)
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
    def control_action(self, client: int, action: str) -> None:
        """A click in a client's own Control panel."""
        control = self.control
        try:
            if action == "take":
                changes = [control.take(client)]
            elif action == "request":
                changes = [control.request(client)]
            elif action == "release":
                changes = [control.release(client)]
            elif action in ("hand over", "keep"):
                requests = control.requests
                if not requests:
                    raise AccessDenied("Nobody has asked for control.")
                changes = [control.hand_over(client, requests[0]) if action == "hand over" else control.keep(client, requests[0])]
            else:
                raise AccessDenied(f"unknown action {action!r}")
        except AccessDenied as exc:
            self._notify(client, "Control", str(exc), force=True)
            self.journal.write(f"control: {control.label(client)} tried to {action}: {exc}", "WARN", None)
            return
        self._apply(changes)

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

    def _on_connect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        if cid in self._rejected:
            return
        label = f"client {cid}"
        peer = self._peer(cid)
        if peer:
            label += f" from {peer}"
        self._screen_client_scope(client)
        changes = self.control.join(cid, label)
        if self._folder is not None:
            with self._folder_lock, self._folder:  # one `with` on a folder at a time (connects run in parallel)
                panel = _ClientPanel(self, client)
            with self._lock:
                self._panels[cid] = panel
        self._apply(changes)

    def _on_disconnect(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        if cid in self._rejected:
            self._rejected.discard(cid)
            return
        with self._lock:
            self._panels.pop(cid, None)
            self._last_notice.pop(cid, None)
            for key in [k for k in self._buckets if k[0] == cid]:
                del self._buckets[key]
        was_holder = self.control.holder == cid
        label = self.control.label(cid)
        changes = self.control.leave(cid)
        if was_holder:
            busy = self.session.busy
            with acting_as(f"deadman: {label} (operator) disconnected"):
                self.session.stop()
            if busy is not None:
                self.journal.write(f"deadman: the operator {label} disconnected during {busy}; Stop sent", "WARN")
        self._apply(changes)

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
        """True: let viser dispatch ``message``. False: refused (notified and recorded)."""
        kind = type(message)
        if kind is vm.ViewerCameraMessage:
            return True  # the client's own viewpoint
        blocked = BLOCKED_MESSAGES.get(kind)
        if blocked is not None:
            self._refuse(client, f"refused {kind.__name__} from {self.control.label(client)}: {blocked}", kind.__name__)
            return False
        if kind is vm.GuiUpdateMessage:
            return self._screen_gui(client, message)
        if kind in _TRANSFORM_MESSAGES:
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
            elif type(message) in BLOCKED_MESSAGES:
                return  # refused (and recorded) by the server-level screen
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
