"""Hostile input: every bad argument or message is answered with a message, never a traceback or a
stuck session; Stop preempts a detect or a plan; a short run of the fuzz benchmark."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from viser import _messages as vm

from benchmarks.viser_client import RawClient, uuid_of
from console.events import Refused
from console.serve import RunningConsole
from console.session import Session, SessionConfig, SessionError
from tests.integration.test_console_events import EventLog
from tests.support.cells import crafted_world, hold_call
from tests.support.served import TEST_TOKEN, recorded_events, served_console, wait_until


@pytest.fixture()
def session(tmp_path: Path) -> Iterator[Session]:
    s = Session(SessionConfig(record_path=tmp_path / "hostile.rrd"), cell=crafted_world())
    yield s
    s.close()


NOT_RIGID = [
    (np.diag([2.0, 2.0, 2.0, 1.0]), "not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "mirror"),
    (np.array([[1, 0.3, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]], float), "not orthonormal"),
    (np.full((4, 4), np.nan), "not a finite"),
    (np.eye(3), "4x4"),
    ("a pose", "not a 4x4 matrix"),
    (np.vstack([np.eye(4)[:3], [1.0, 0, 0, 1]]), "last row"),
    (np.eye(4) + np.pad(np.array([[0, 0, 0, 1e3]]), ((0, 3), (0, 0))), "from the work cell"),
]


def test_hostile_session_arguments_are_refused_with_a_message(session: Session) -> None:
    log = EventLog(session)
    session.detect("red cube")
    grasps = session.snapshot().grasps
    session.select_grasp(next(i for i, g in enumerate(grasps) if g.valid))
    cases: list[tuple[str, tuple[Any, ...], str]] = [
        ("detect", ("red\x00cube",), "control character"),
        ("detect", ("\u202eebuc der",), "U+202E"),
        ("detect", ("red\u200bcube",), "U+200B"),
        ("detect", (42,), "must be text"),
        ("detect", ("x" * 5000,), "too long"),
        ("select_detection", ("0",), "whole number"),
        ("select_detection", (float("nan"),), "whole number"),
        ("select_detection", (True,), "whole number"),
        ("select_detection", (10**30,), "does not exist"),
        ("select_grasp", (1.5,), "whole number"),
        ("select_grasp", (-(10**30),), "does not exist"),
        ("select_detection_at_pixel", (float("nan"), 3.0), "finite"),
        ("select_detection_at_pixel", ("x", 3.0), "must be a number"),
        ("set_threshold", ("0.5",), "between 0 and 1"),
        ("set_threshold", (float("inf"),), "between 0 and 1"),
        ("new_scene", (2**40,), "at most 2147483647"),
        ("new_scene", (1.5,), "whole number"),
        ("new_scene", (True,), "whole number"),
        *[("adjust_grasp", (pose,), why) for pose, why in NOT_RIGID],
    ]
    for name, args, why in cases:
        with pytest.raises(SessionError, match=None) as refused:
            getattr(session, name)(*args)
        assert why in str(refused.value), (name, args, str(refused.value))
    assert len(log.of(Refused)) == len(cases)
    # Still working, with the selection it had.
    assert session.snapshot().selected_grasp is not None
    assert session.detect("blue ball").detections


def test_stop_preempts_a_running_detect(session: Session) -> None:
    entered, release = hold_call(session.pipeline, "detect")
    outcome: list[BaseException | None] = []

    def run() -> None:
        try:
            session.detect("red cube")
            outcome.append(None)
        except SessionError as exc:
            outcome.append(exc)

    worker = threading.Thread(target=run)
    worker.start()
    assert entered.wait(30)
    session.stop()
    release.set()
    worker.join(60)
    assert isinstance(outcome[0], SessionError) and "cancelled by Stop" in str(outcome[0])
    assert session.snapshot().detections == () and session.busy is None
    assert session.detect("red cube").detections  # the next Detect is unaffected


def test_stop_preempts_grasp_planning_and_the_pick_it_leads_to(session: Session) -> None:
    session.detect("red cube")
    selected = session.snapshot().selected_detection_index
    entered, release = hold_call(session.pipeline, "plan")
    errors: list[BaseException] = []
    worker = threading.Thread(target=lambda: _catch(errors, session.select_detection, 0))
    worker.start()
    assert entered.wait(30)
    session.stop()
    release.set()
    worker.join(60)
    assert errors and "grasp planning was cancelled" in str(errors[0])
    assert session.snapshot().selected_detection_index == selected
    # Stop while Execute is still planning its motion: the arm never moves.
    grasps = session.snapshot().grasps
    session.select_grasp(next(i for i, g in enumerate(grasps) if g.valid))
    moved: list[bool] = []
    execute = session.cell.execute
    session.cell.execute = lambda *a, **k: moved.append(True) or execute(*a, **k)  # type: ignore[method-assign]
    entered, release = hold_call(session.pipeline, "make_plan")
    errors.clear()
    worker = threading.Thread(target=lambda: _catch(errors, session.execute))
    worker.start()
    assert entered.wait(30)
    session.stop()
    release.set()
    worker.join(60)
    assert errors and "before the arm moved" in str(errors[0]) and not moved
    assert not session.snapshot().episodes


def _catch(errors: list[BaseException], call: Any, *args: Any) -> None:
    try:
        call(*args)
    except SessionError as exc:
        errors.append(exc)


@pytest.fixture(scope="module")
def console(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningConsole]:
    with served_console(tmp_path_factory.mktemp("fuzz") / "fuzz.rrd") as running:
        yield running


def test_hostile_messages_are_refused_at_the_gate(console: RunningConsole, capfd: pytest.CaptureFixture[str]) -> None:
    client = RawClient(f"ws://127.0.0.1:{console.port}/?token={TEST_TOKEN}")
    try:
        wait_until(lambda: console.gate.control.holder is not None, what="the operator")
        gui = console.gui
        threshold = uuid_of(gui.query_panel.threshold)
        before = sum(console.gate.refusals.values())
        threshold_before = console.session.threshold
        hostile: list[vm.Message] = [
            vm.GuiUpdateMessage(threshold, {"value": float("nan")}),
            vm.GuiUpdateMessage(threshold, {"value": 1e308}),
            vm.GuiUpdateMessage(threshold, {"value": "0.5"}),
            vm.GuiUpdateMessage(threshold, {"value": 0.5, "label": "pwned"}),
            vm.GuiUpdateMessage(uuid_of(gui.query_panel.query), {"value": "x" * 3000}),
            vm.GuiUpdateMessage(uuid_of(gui.query_panel.query), {"value": ["red", "cube"]}),
            vm.GuiUpdateMessage(uuid_of(gui.scene_panel.seed), {"value": 2.5}),
            vm.GuiUpdateMessage(uuid_of(gui.camera_panel.detections.handle), {"value": "not an option"}),
            vm.TransformControlsUpdateMessage("/anything", (0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
            vm.TransformControlsUpdateMessage("/anything", (1.0, 0.0, 0.0, 0.0), (float("inf"), 0.0, 0.0)),
            vm.SceneNodeClickMessage("/x", None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.5, 0.5), None),
            vm.ShareUrlRequest(),
            vm.GuiButtonHoldMessage(uuid_of(gui.execute_panel.execute_button), 10.0),
        ]
        for message in hostile:
            client.send(message)
        wait_until(lambda: sum(console.gate.refusals.values()) >= before + len(hostile), timeout_s=20,
                   what="every hostile message refused")
        assert console.session.threshold == threshold_before  # nothing hostile got through
        time.sleep(0.5)
        assert not client.closed.is_set()
        assert "Traceback" not in capfd.readouterr().err
        events = recorded_events(console)
        assert sum(e.startswith("access: refused") for e in events) >= 5, events[-20:]
    finally:
        client.close()


def test_rapid_clicks_leave_no_backlog(console: RunningConsole) -> None:
    client = RawClient(f"ws://127.0.0.1:{console.port}/?token={TEST_TOKEN}")
    try:
        wait_until(lambda: console.gate.control.holder is not None, what="the operator")
        gui, session = console.gui, console.session
        client.set_value(uuid_of(gui.query_panel.query), "red cube")
        time.sleep(0.3)
        detect = uuid_of(gui.query_panel.detect_button)
        for _ in range(200):
            client.click(detect)
        started = time.monotonic()
        time.sleep(1.0)
        wait_until(lambda: session.busy is None, timeout_s=60, what="the session to settle")
        # A burst of 200 clicks runs a handful of detects, not 200: the rest are refused at once.
        assert time.monotonic() - started < 45
        assert console.gate.refusals["flood inputs"] + console.gate.refusals["queue full"] > 100
    finally:
        client.close()


@pytest.mark.slow
def test_a_short_fuzz_run(tmp_path: Path) -> None:
    from benchmarks.fuzz import run

    report = run(800, 250, seed=1, record=tmp_path / "fuzz.rrd", cell_factory=crafted_world, pace_s=0.002)
    assert report["unhandled_exceptions"] == 0, report["unhandled"]
    assert report["refusals"]["all_in_recording"], report["refusals"]
    assert report["refusals"]["access_counted"] > 100 and report["refusals"]["session_published"] > 50
    assert report["pick_after"]["success"], report["pick_after"]
