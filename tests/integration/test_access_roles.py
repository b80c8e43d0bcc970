"""Roles on a served console: one operator commands, observers watch; handover; the deadman; Stop.

Each browser tab is a raw viser client through the auth proxy (benchmarks.viser_client), so
every command is judged by the server for the client that sent it, exactly as from a page.
"""

from __future__ import annotations

import base64
import contextlib
import os
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator

import pytest
from viser import _messages as vm

from access import acting_as
from benchmarks.viser_client import SUBPROTOCOL, RawClient, camera_message, encode, uuid_of
from console.events import Busy, DetectionsFound, PickFinished
from console.serve import RunningConsole
from console.session import Session, SessionError
from tests.integration.test_console_events import EventLog
from tests.support.cells import hold_execution
from tests.support.served import TEST_TOKEN, recorded_events, served_console, wait_until


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningConsole]:
    with served_console(tmp_path_factory.mktemp("roles") / "roles.rrd") as running:
        yield running


@pytest.fixture()
def tabs(console: RunningConsole) -> Iterator[list[tuple[RawClient, int]]]:
    """Two tabs, connected in order: the first holds control, the second observes. Yields
    [(client, client_id), ...]; both closed afterwards (and the session left idle)."""
    opened: list[tuple[RawClient, int]] = []

    def open_tab() -> tuple[RawClient, int]:
        before = set(console.gate.control.clients)
        client = RawClient(f"ws://127.0.0.1:{console.port}/?token={TEST_TOKEN}")
        wait_until(lambda: bool(set(console.gate.control.clients) - before), what="the tab to join")
        (cid,) = set(console.gate.control.clients) - before
        # Joined when its websocket opened; its Control panel comes once viser counts it connected.
        wait_until(lambda: cid in console.gate._panels, what="the tab's Control panel")
        opened.append((client, cid))
        return client, cid

    wait_until(lambda: not console.gate.control.clients, what="the previous test's tabs to leave")
    open_tab()
    open_tab()
    try:
        yield opened
    finally:
        for client, _ in opened:
            client.close()
        wait_until(lambda: not console.gate.control.clients, what="the tabs to leave")
        wait_until(lambda: console.session.busy is None, timeout_s=120, what="the session to be idle")


def ready_to_execute(session: Session) -> None:
    """A fresh scene, the red cube detected and its best valid grasp selected (directly on the session)."""
    session.reset()
    session.detect("red cube")
    grasps = session.snapshot().grasps
    session.select_grasp(next(i for i, g in enumerate(grasps) if g.valid))


def test_first_tab_operates_second_observes(console: RunningConsole, tabs: list[tuple[RawClient, int]]) -> None:
    (_, first), (observer, second) = tabs
    control = console.gate.control
    assert control.holder == first and control.role(second) == "observer"
    panel = console.gate._panels[second]
    wait_until(lambda: "Observing" in panel.role.content, what="the observer's panel")
    assert panel.request.visible and not panel.release.visible
    assert observer.wait_for(lambda c: "GuiMarkdownMessage" in c.types and "PointCloudMessage" in c.types)


def test_an_observers_execute_is_refused_on_the_server(console: RunningConsole, tabs: list[tuple[RawClient, int]]) -> None:
    (operator, first), (observer, second) = tabs
    session = console.session
    ready_to_execute(session)
    log = EventLog(session)
    observer.click(uuid_of(console.gui.execute_panel.execute_button))
    wait_until(lambda: any("refused 'Execute'" in e and f"client {second}" in e for e in recorded_events(console)),
               what="the refusal in the recording")
    assert not log.of(Busy) and not log.of(PickFinished), "the observer's Execute reached the session"
    assert observer.wait_for(lambda c: "NotificationShowMessage" in c.types), "the observer was not told"
    # Typing in the shared query box is refused too (and put back in the observer's page).
    observer.set_value(uuid_of(console.gui.query_panel.query), "the blue ball")
    wait_until(lambda: any("refused 'Query'" in e for e in recorded_events(console)), what="the query refusal")
    assert console.gui.query_panel.query.value != "the blue ball"
    # The operator's Execute runs, and the recording says who gave it.
    operator.click(uuid_of(console.gui.execute_panel.execute_button))
    finished = log.wait_for(PickFinished, timeout_s=120)
    assert finished.success, finished.message
    events = recorded_events(console)
    assert any(e.startswith("execute grasp") and f"client {first}" in e and "operator" in e for e in events), events


def test_a_tab_commands_before_viser_counts_it_connected(console: RunningConsole) -> None:
    """viser counts a page as connected only after its first camera message, and runs its connect
    callbacks on a thread pool; the gate joins the page when its websocket opens, so input sent
    before that camera message is the operator's, not an unknown observer's."""
    wait_until(lambda: not console.gate.control.clients, what="an empty room")
    query = console.gui.query_panel.query
    client = RawClient(f"ws://127.0.0.1:{console.port}/?token={TEST_TOKEN}", announce=False)
    try:
        client.set_value(uuid_of(query), "the blue ball")  # at once: no camera message sent, ever
        wait_until(lambda: query.value == "the blue ball", timeout_s=10, what="the text on the server")
        (cid,) = console.gate.control.clients
        assert console.gate.control.holder == cid
        assert not any("refused 'Query'" in e and f"client {cid} from" in e for e in recorded_events(console))
    finally:
        client.close()
        query.value = ""
        wait_until(lambda: not console.gate.control.clients, what="the tab to leave")


def test_enter_in_the_query_box_detects_for_the_operator_only(
    console: RunningConsole, tabs: list[tuple[RawClient, int]]
) -> None:
    (operator, first), (observer, second) = tabs
    gui, gate = console.gui, console.gate
    form, query = uuid_of(gui.query_panel.form), gui.query_panel.query
    log = EventLog(console.session)
    operator.set_value(uuid_of(query), "red cube")
    wait_until(lambda: query.value == "red cube", what="the query on the server")
    operator.send(vm.GuiFormDirtyMessage(form))  # what a page sends after the first keystroke in a form
    operator.send(vm.GuiFormSubmitMessage(form))  # Enter
    found = log.wait_for(DetectionsFound, timeout_s=60)
    assert found.query == "red cube", found  # the detect ran on the text the operator typed
    wait_until(lambda: console.session.busy is None, what="the detect to end")
    events = recorded_events(console)
    assert any(e.startswith("detect query='red cube'") and f"client {first}" in e for e in events), events
    # The dirty notice is dropped without a word: no refusal, no toast for typing.
    assert gate.dropped["GuiFormDirtyMessage"] >= 1 and not any("Form" in reason for reason in gate.refusals)
    toasts = [m for m in operator.messages if m.get("type") == "NotificationShowMessage"]
    assert not any("form" in str(m).lower() for m in toasts), toasts
    # An observer's Enter is refused like any command, and recorded.
    observer.send(vm.GuiFormSubmitMessage(form))
    wait_until(lambda: any("refused Enter in the form" in e and f"client {second}" in e for e in recorded_events(console)),
               what="the observer's Enter refused")
    assert len(log.of(DetectionsFound)) == 1, "the observer's Enter reached the session"
    # The form is kept marked dirty in every page, so no page sends the dirty notice at all.
    dirty = [m for m in observer.messages if m.get("type") == "GuiFormDirtyMessage" and m.get("uuid") == form]
    assert dirty, "the pages were not told the form is dirty"
    query.value = ""


def test_handover_needs_the_holders_confirmation(console: RunningConsole, tabs: list[tuple[RawClient, int]]) -> None:
    (operator, first), (observer, second) = tabs
    gate, control = console.gate, console.gate.control
    observer.click(uuid_of(gate._panels[second].request))
    wait_until(lambda: control.requests == (second,), what="the request")
    assert control.holder == first, "asking is not taking"
    assert operator.wait_for(lambda c: "NotificationShowMessage" in c.types), "the holder was not told"
    wait_until(lambda: gate._panels[first].hand_over.visible, what="the holder's Hand over button")
    # The observer cannot hand control to itself: the holder's buttons are in the holder's page only,
    # and a click on a uuid it was never sent is not a command.
    observer.click(uuid_of(gate._panels[first].hand_over))
    operator.click(uuid_of(gate._panels[first].hand_over))
    wait_until(lambda: control.holder == second, what="the handover")
    assert control.role(first) == "observer"
    # The new operator releases; nobody asked, so control is free until someone takes it.
    observer.click(uuid_of(gate._panels[second].release))
    wait_until(lambda: control.holder is None, what="the release")
    operator.click(uuid_of(gate._panels[first].take))
    wait_until(lambda: control.holder == first, what="the take")
    events = recorded_events(console)
    for needle in ("asked", "handed control over", "released control", "took control"):
        assert any("control: " in e and needle in e for e in events), (needle, events)


def test_the_deadman_stops_the_arm_when_the_operator_disconnects(
    console: RunningConsole, tabs: list[tuple[RawClient, int]]
) -> None:
    (operator, first), (_, _second) = tabs
    session = console.session
    ready_to_execute(session)
    log = EventLog(session)
    entered, release = hold_execution(session)
    operator.click(uuid_of(console.gui.execute_panel.execute_button))
    assert entered.wait(60), "the pick did not start"
    assert session.busy == "execute"
    operator.connection.close()  # the operator's tab goes away mid-pick
    wait_until(lambda: first not in console.gate.control.clients, what="the disconnect")
    release.set()
    finished = log.wait_for(PickFinished, timeout_s=120)
    assert not finished.success and finished.failure == "stopped", finished
    events = recorded_events(console)
    assert any("deadman" in e and "disconnected during execute" in e for e in events), events
    assert any(e.startswith("stop requested") and "deadman" in e for e in events), events
    assert console.gate.control.holder is None  # nobody asked: control is free, not handed to a bystander


def test_anyone_may_stop_and_is_recorded(console: RunningConsole, tabs: list[tuple[RawClient, int]]) -> None:
    (operator, _), (observer, second) = tabs
    session = console.session
    ready_to_execute(session)
    log = EventLog(session)
    entered, release = hold_execution(session)
    operator.click(uuid_of(console.gui.execute_panel.execute_button))
    assert entered.wait(60)
    observer.click(uuid_of(console.gui.execute_panel.stop_button))
    wait_until(lambda: session._stop.is_set(), what="the observer's Stop")
    release.set()
    finished = log.wait_for(PickFinished, timeout_s=120)
    assert finished.failure == "stopped"
    events = recorded_events(console)
    assert any(e.startswith("stop requested") and f"client {second}" in e and "observer" in e for e in events), events


def silent_tab(console: RunningConsole) -> socket.socket:
    """A tab that connects, says hello, then goes silent: it never answers a ping again (a browser
    that froze, a laptop lid closed, a cable pulled)."""
    sock = socket.create_connection(("127.0.0.1", console.port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    sock.sendall(
        (
            f"GET /?token={TEST_TOKEN} HTTP/1.1\r\nHost: 127.0.0.1:{console.port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
            f"Sec-WebSocket-Protocol: {SUBPROTOCOL}\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += sock.recv(1)
    assert head.startswith(b"HTTP/1.1 101"), head
    payload = encode(camera_message())
    mask = os.urandom(4)
    masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
    length = struct.pack("!BH", 0x80 | 126, len(payload)) if len(payload) >= 126 else bytes([0x80 | len(payload)])
    sock.sendall(bytes([0x82]) + length + mask + masked)
    return sock  # and never read from again


def test_the_deadman_trips_when_the_operators_browser_goes_silent(console: RunningConsole) -> None:
    wait_until(lambda: not console.gate.control.clients, what="an empty room")
    session = console.session
    ready_to_execute(session)
    log = EventLog(session)
    sock = silent_tab(console)
    try:
        wait_until(lambda: console.gate.control.holder is not None, what="the silent tab to hold control")
        holder = console.gate.control.holder
        entered, release = hold_execution(session)
        with acting_as("test"):
            session_thread = threading.Thread(target=lambda: _quiet(session.execute))
            session_thread.start()
        assert entered.wait(60)
        started = time.monotonic()
        wait_until(lambda: holder not in console.gate.control.clients, timeout_s=30, what="the silent tab dropped")
        noticed_s = time.monotonic() - started
        release.set()
        finished = log.wait_for(PickFinished, timeout_s=120)
        session_thread.join(60)
        assert finished.failure == "stopped", finished
        assert noticed_s < 10, f"a silent operator was noticed only after {noticed_s:.1f} s"
        assert any("deadman" in e for e in recorded_events(console))
    finally:
        sock.close()


def _quiet(call: Callable[[], object]) -> None:
    with contextlib.suppress(SessionError):
        call()
