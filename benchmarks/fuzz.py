"""Fuzz benchmark: thousands of hostile GUI messages and session calls; nothing breaks, everything refused is recorded.

    python -m benchmarks.fuzz --messages 10000 --calls 2000 --seed 0 --json benchmarks/results/fuzz.json

The console is served as ``pick-console`` serves it (auth proxy, access gate, GUI; token; loopback
only) on a seeded scene. Two raw websocket clients through the proxy (what a browser tab sends,
without a browser): the operator, who holds control, sends most messages; an observer sends the
rest. Messages are drawn at random:

- GUI updates to real controls with hostile values (NaN, +-inf, 1e308, 2**70, wrong types, None,
  nested lists and dicts, strings with control, format and bidi characters, emoji, 5000 characters),
  extra properties, unknown control ids; clicks on every button (Detect, Execute, Stop, New scene,
  Reset...), rapid repeats;
- gizmo poses (non-unit, zero, NaN quaternions; positions 1e6 m away), scene clicks with NaN or zero
  rays, command-palette triggers, share-URL / upload / held-button / pointer messages, malformed
  bytes and text frames.

Then direct session calls (the API a script or the GUI uses) with hostile arguments: indices that are
strings, floats, NaN, bools, 10**30; seeds out of range; pixels at NaN; poses that scale, shear or
mirror; queries with NUL, U+202E, zero-width characters; thresholds as text.

Counted as an unhandled exception: a session call raising anything but ``SessionError``; a
traceback printed to stderr (viser's callback errors, asyncio task errors, thread errors); an
"Internal error" the GUI shows. Afterwards the session must complete a pick through the operator's
websocket (query, Detect, Execute), and every refusal must be in the recording: each SessionError
as a "refused:" event, each refusal by the gate or the proxy as an "access: refused" line (repeats
within a second folded into one line with its count).
"""

from __future__ import annotations

import argparse
import io
import os
import random
import re
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._report import write_report

TOKEN = "fuzz-token-" + "f" * 21
HOSTILE_STRINGS = [
    "",
    " ",
    "red cube",
    "the blue ball",
    "\x00",
    "red\x00cube",
    "\u202eebuc der",
    "red\u200bcube",
    "\ufeffred cube",
    "💥 cube",
    "cube; ball; mug; duck; teddy; lego; jenga; domino; sphere",
    "a" * 5000,
    "<img src=x onerror=alert(1)>",
    "| # | injected |",
    "\n\n\t",
    "Ω≈ç√∫˜µ≤≥÷",
]
HOSTILE_NUMBERS: list[Any] = [0, 1, -1, 0.5, 2**31, 2**70, -(2**70), 1e308, -1e308, float("nan"), float("inf"), float("-inf"), 1e-320, 3.5]


def hostile_value(rng: random.Random) -> Any:
    kind = rng.random()
    if kind < 0.3:
        return rng.choice(HOSTILE_NUMBERS)
    if kind < 0.55:
        return rng.choice(HOSTILE_STRINGS)
    if kind < 0.65:
        return rng.choice([True, False, None])
    if kind < 0.8:
        return [rng.choice(HOSTILE_NUMBERS) for _ in range(rng.randint(0, 5))]
    if kind < 0.9:
        return {"value": rng.choice(HOSTILE_NUMBERS), "x": [1, 2]}
    return [[1, [2, [3]]], "x", None]


class StderrCounter(io.TextIOBase):
    """Passes stderr through and counts the tracebacks and task errors printed to it."""

    PATTERNS = ("Traceback (most recent call last)", "Task exception was never retrieved", "Task failed with exception",
                "Callback failed with exception", "Exception in thread")

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.counts: Counter[str] = Counter()
        self.samples: list[str] = []
        self._lock = threading.Lock()

    def write(self, text: str) -> int:
        with self._lock:
            for pattern in self.PATTERNS:
                n = text.count(pattern)
                if n:
                    self.counts[pattern] += n
            if any(p in text for p in self.PATTERNS) or (self.counts and len(self.samples) < 20 and "Error" in text):
                self.samples.append(text[:2000])
        return self.inner.write(text)

    def flush(self) -> None:
        self.inner.flush()


def gui_handles(console: Any) -> dict[str, Any]:
    """uuid -> handle of every shared GUI input."""
    return dict(console.server.gui._gui_input_handle_from_uuid)


def random_message(rng: random.Random, console: Any, handles: dict[str, Any]) -> Any:
    from viser import _messages as vm

    uuids = list(handles)
    roll = rng.random()
    if roll < 0.45:
        uuid = rng.choice(uuids)
        handle = handles[uuid]
        if isinstance(handle, __import__("viser").GuiButtonHandle) or rng.random() < 0.2:
            return vm.GuiUpdateMessage(uuid, {"value": True})
        if rng.random() < 0.1:
            return vm.GuiUpdateMessage(uuid, {"value": hostile_value(rng), "label": "pwned"})
        if rng.random() < 0.15 and hasattr(handle, "options"):
            return vm.GuiUpdateMessage(uuid, {"value": rng.choice(list(handle.options))})
        return vm.GuiUpdateMessage(uuid, {"value": hostile_value(rng)})
    if roll < 0.5:
        return vm.GuiUpdateMessage(rng.choice(["", "nope", "0" * 36, str(rng.random())]), {"value": hostile_value(rng)})
    if roll < 0.65:
        names = list(console.server.scene._handle_from_transform_controls_name) or ["/grasp/gizmo"]
        name = rng.choice([*names, "/nope"])
        pick = rng.random()
        if pick < 0.15:
            return vm.TransformControlsDragStartMessage(name)
        if pick < 0.25:
            return vm.TransformControlsDragEndMessage(name)
        wxyz = tuple(rng.choice([1.0, 0.0, 0.7071, float("nan"), 10.0, -1.0]) for _ in range(4))
        position = tuple(rng.choice([0.4, 0.0, 0.1, 1e6, float("inf"), -0.2]) for _ in range(3))
        return vm.TransformControlsUpdateMessage(name, wxyz, position)  # type: ignore[arg-type]
    if roll < 0.75:
        names = list(console.server.scene._handle_from_node_name) or ["/x"]
        ray = tuple(rng.choice([0.0, 1.0, -1.0, float("nan"), 1e300]) for _ in range(3))
        return vm.SceneNodeClickMessage(rng.choice(names), None, (1.0, 1.0, 1.0), ray, (0.5, 0.5), None)  # type: ignore[arg-type]
    if roll < 0.8:
        commands = list(console.server.gui._command_handle_from_uuid) or ["nope"]
        return vm.CommandTriggerMessage(rng.choice([*commands, "nope"]))
    if roll < 0.88:
        return rng.choice([
            vm.ShareUrlRequest(),
            vm.GuiButtonHoldMessage(rng.choice(uuids), 10.0),
            vm.ScenePointerMessage("click", (0.0, 0.0, 1.0), (0.0, 0.0, -1.0), ((0.5, 0.5),), None),
        ])
    if roll < 0.94:
        return b"\x81\xa4type\xa9NotAThing" if rng.random() < 0.5 else bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 64)))
    return "a text frame"


def random_call(rng: random.Random, session: Any) -> tuple[str, tuple[Any, ...]]:
    """A session method and hostile arguments for it."""
    bad_index = [rng.choice(["0", 1.5, float("nan"), True, None, 10**30, -10**30, [0], -1, 0, 1, 2])]
    rot = np.eye(4)
    poses = [
        np.diag([2.0, 2.0, 2.0, 1.0]),
        np.diag([1.0, 1.0, -1.0, 1.0]),
        np.array([[1, 0.5, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float),
        np.full((4, 4), np.nan),
        np.zeros((3, 3)),
        "pose",
        [[1, 2], [3, 4]],
        rot + np.array([[0, 0, 0, 1e6], [0] * 4, [0] * 4, [0] * 4]),
        rot,
    ]
    choice = rng.random()
    if choice < 0.2:
        return "detect", (rng.choice([*HOSTILE_STRINGS, 5, None, b"red", ["red cube"]]),)
    if choice < 0.35:
        return "select_detection", tuple(bad_index)
    if choice < 0.5:
        return "select_grasp", tuple(bad_index)
    if choice < 0.6:
        return "select_detection_at_pixel", (rng.choice([*HOSTILE_NUMBERS, "x"]), rng.choice(HOSTILE_NUMBERS))
    if choice < 0.72:
        return "adjust_grasp", (rng.choice(poses),)
    if choice < 0.82:
        return "set_threshold", (rng.choice([*HOSTILE_NUMBERS, "0.5", None, [0.5]]),)
    if choice < 0.88:
        return "new_scene", (rng.choice([-1, 2**40, 1.5, "3", True, float("nan"), None if rng.random() < 0.1 else -5]),)
    if choice < 0.94:
        return "stop", ()
    return "execute", ()


def parse_folded(events: list[str], prefix: str) -> int:
    """Refusals recorded by the access journal: one per line plus the folded counts."""
    total = 0
    for event in events:
        if event.startswith(prefix):
            match = re.search(r"\(x(\d+) more in ", event)
            total += int(match.group(1)) if match else 1
    return total


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.fuzz", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--messages", type=int, default=10_000, help="random websocket messages (default 10000)")
    parser.add_argument("--calls", type=int, default=2_000, help="random direct session calls (default 2000)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=4)
    parser.add_argument("--pace-ms", type=float, default=1.0, help="pause between messages (default 1 ms)")
    parser.add_argument("--record", type=Path, default=Path("runs/fuzz.rrd"))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    report = run(args.messages, args.calls, seed=args.seed, objects=args.objects, record=args.record,
                 pace_s=args.pace_ms / 1000.0)
    write_report(report, args.json)
    return 0 if report["unhandled_exceptions"] == 0 and report["pick_after"]["success"] else 1


def run(messages: int, calls: int, *, seed: int = 0, objects: int = 4, record: Path, pace_s: float = 0.001,
        cell_factory: Any = None) -> dict[str, Any]:
    """The fuzz run (see the module docstring); returns the report."""
    from access import GateLimits
    from benchmarks.viser_client import RawClient, uuid_of
    from console.events import DetectionsFound, PickFinished, Refused
    from console.serve import start_console
    from console.session import Session, SessionConfig, SessionError
    from recordings import read_recording

    load_before = os.getloadavg()
    stderr = StderrCounter(sys.stderr)
    sys.stderr = stderr
    thread_errors: list[str] = []
    previous_hook = threading.excepthook
    threading.excepthook = lambda hook_args: thread_errors.append(repr(hook_args.exc_value))
    rng = random.Random(seed)
    record.parent.mkdir(parents=True, exist_ok=True)
    config = SessionConfig(seed=seed, num_objects=objects, record_path=record, graspable_only=True)
    session = Session(config, cell=cell_factory(seed) if cell_factory else None,
                      cell_factory=cell_factory)
    refusals_published: list[str] = []
    picks: list[Any] = []
    detections: list[Any] = []

    def watch(event: Any) -> None:
        if isinstance(event, Refused) and not event.message.startswith("Recording stopped"):
            refusals_published.append(event.message)
        elif isinstance(event, PickFinished):
            picks.append(event)
        elif isinstance(event, DetectionsFound):
            detections.append(event)

    session.subscribe(watch)
    initial_threshold = session.threshold
    # Limits high enough that the fuzz reaches the value checks (the default limits are tested apart).
    console = start_console(session, host="127.0.0.1", port=0, token=TOKEN, verbose=False,
                            limits=GateLimits(inputs_per_s=400, inputs_burst=800, poses_per_s=400, poses_burst=800))
    internal_errors: list[str] = []
    show_error = console.gui.status_panel.show_error

    def counting_show_error(message: str) -> None:
        if message.startswith("Internal error"):
            internal_errors.append(message)
        show_error(message)

    console.gui.status_panel.show_error = counting_show_error  # type: ignore[method-assign]
    loop_errors: list[str] = []
    for loop in (console.server._event_loop, console.proxy._loop):
        if loop is not None:
            loop.set_exception_handler(lambda _loop, context: loop_errors.append(str(context.get("message"))))
    url = f"ws://127.0.0.1:{console.port}/?token={TOKEN}"
    started = time.perf_counter()
    try:
        operator = RawClient(url)
        deadline = time.monotonic() + 30
        while console.gate.control.holder is None and time.monotonic() < deadline:
            time.sleep(0.05)
        observer = RawClient(url)
        time.sleep(1.0)
        handles = gui_handles(console)
        sent: Counter[str] = Counter()
        unsendable = 0
        delivered = 0
        while delivered < messages:
            client = operator if rng.random() < 0.8 else observer
            message = random_message(rng, console, handles)
            try:
                if isinstance(message, (bytes, str)):
                    client.send_raw(message)
                    sent["raw"] += 1
                else:
                    client.send(message)
                    sent[type(message).__name__] += 1
            except (OverflowError, TypeError, ValueError):  # msgpack cannot carry it (2**70): nor can a browser
                unsendable += 1
                continue
            delivered += 1
            if pace_s:
                time.sleep(pace_s)
            if delivered % 1000 == 0:
                print(f"fuzz: {delivered} messages", file=sys.__stderr__, flush=True)
        messages_s = time.perf_counter() - started
        # Let the queued commands finish before the direct calls.
        wait_idle(session, 300)
        call_results: Counter[str] = Counter()
        call_errors: list[str] = []
        calls_started = time.perf_counter()
        for _ in range(calls):
            name, call_args = random_call(rng, session)
            try:
                getattr(session, name)(*call_args)
                call_results[f"{name} ok"] += 1
            except SessionError:
                call_results[f"{name} refused"] += 1
            except Exception as exc:
                call_errors.append(f"{name}{call_args!r:.80}: {type(exc).__name__}: {exc}")
        calls_s = time.perf_counter() - calls_started
        wait_idle(session, 300)

        # The session still picks: what an operator does after a mess (fresh scene, the threshold put
        # back), then the query, Detect and Execute over the operator's websocket.
        pick_started = time.perf_counter()
        session.new_scene(seed)
        session.set_threshold(initial_threshold)
        from benchmarks.session_soak import target_queries

        queries = target_queries(session, np.random.default_rng(seed)) if cell_factory is None else ["red cube"]
        pick: dict[str, Any] = {"query": None, "valid_grasps": 0, "success": False}
        valid: list[int] = []
        for query in queries:
            found_before = len(detections)
            operator.set_value(uuid_of(console.gui.query_panel.query), query)
            time.sleep(0.5)
            operator.click(uuid_of(console.gui.query_panel.detect_button))
            wait_for(lambda found_before=found_before: len(detections) > found_before, 120)
            wait_idle(session, 60)
            valid = [i for i, g in enumerate(session.snapshot().grasps) if g.valid]
            pick |= {"query": query, "valid_grasps": len(valid)}
            if valid:
                break
        if valid:
            session.select_grasp(valid[0])
            picked_before = len(picks)
            operator.click(uuid_of(console.gui.execute_panel.execute_button))
            wait_for(lambda: len(picks) > picked_before, 300)
            if len(picks) > picked_before:
                pick |= {"success": bool(picks[-1].success), "outcome": picks[-1].message}
        pick["wall_s"] = round(time.perf_counter() - pick_started, 2)
        operator.close()
        observer.close()
        time.sleep(1.0)
    finally:
        console.gate.journal.sync()
        console.close()
        session.close()
        sys.stderr = stderr.inner
        threading.excepthook = previous_hook

    events = read_recording(record).events
    recorded_session_refusals = sum(e.startswith("refused: ") for e in events)
    recorded_access_refusals = parse_folded(events, "access: refused")
    unhandled = (
        len(call_errors) + sum(stderr.counts.values()) + len(thread_errors) + len(internal_errors) + len(loop_errors)
    )
    return {
        "benchmark": "fuzz",
        "messages_sent": messages,
        "messages_by_type": dict(sent.most_common()),
        "messages_not_encodable": unsendable,
        "session_calls": calls,
        "session_calls_by_result": dict(sorted(call_results.items())),
        "unhandled_exceptions": unhandled,
        "unhandled": {
            "session_calls": call_errors[:20],
            "stderr": dict(stderr.counts),
            "stderr_samples": stderr.samples[:5],
            "threads": thread_errors[:10],
            "gui_internal_errors": internal_errors[:10],
            "event_loop": loop_errors[:10],
        },
        "refusals": {
            "session_published": len(refusals_published),
            "session_recorded": recorded_session_refusals,
            "access_counted": console.gate.journal.written_refusals,
            "access_recorded": recorded_access_refusals,
            "access_by_reason": dict(console.gate.refusals.most_common(25)),
            "proxy_dropped_malformed": console.proxy.stats.dropped_messages,
            "all_in_recording": recorded_session_refusals == len(refusals_published)
            and recorded_access_refusals == console.gate.journal.written_refusals,
        },
        "gate_passed": console.gate.passed,
        "picks_during_fuzz": len(picks) - (1 if pick["success"] else 0),
        "pick_after": pick,
        "messages_s": round(messages_s, 1),
        "calls_s": round(calls_s, 1),
        "recording": str(record),
        "recorded_events": len(events),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
    }


def wait_idle(session: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    quiet_since = None
    while time.monotonic() < deadline:
        if session.busy is None:
            quiet_since = quiet_since or time.monotonic()
            if time.monotonic() - quiet_since > 1.0:
                return
        else:
            quiet_since = None
        time.sleep(0.1)


def wait_for(condition: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.05)
    return bool(condition())


if __name__ == "__main__":
    raise SystemExit(main())
