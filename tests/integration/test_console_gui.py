"""The GUI stays on its side of the session: it draws from snapshots and sends commands, nothing else.

Checked twice: statically (every use of the session in console/gui/ is a snapshot, a subscription
or a command), and at run time (a GUI over a guarded session goes through detect -> select by list
and by pixel -> adjust -> execute -> reset, and the guard records anything else it is asked for).
"""

from __future__ import annotations

import ast
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest

from console import Session, SessionConfig
from console.events import GraspAdjusted, GraspSelected, GraspsPlanned, PickFinished, SceneChanged
from console.gui import ConsoleGui, serve
from recordings import read_recording
from tests.integration.test_console_events import EventLog
from tests.support.cells import crafted_world

GUI_DIR = Path(__file__).resolve().parents[2] / "console" / "gui"

SESSION_API_FOR_THE_GUI = frozenset(
    {
        "snapshot",
        "subscribe",
        "detect",
        "set_threshold",
        "select_detection",
        "select_detection_at_pixel",
        "select_grasp",
        "adjust_grasp",
        "log_adjustment",
        "execute",
        "declutter",
        "stop",
        "new_scene",
        "reset",
        "warm_up",
        "set_pick_speed",
        "set_arm_silhouette",
    }
)
"""What the GUI may use of a Session: its snapshot, its events and the operator's commands."""


def session_uses(source: str) -> set[str]:
    """Attributes read or written on ``session`` / ``self.session`` anywhere in the source."""
    used: set[str] = set()
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Attribute):
            continue
        owner = node.value
        if (isinstance(owner, ast.Name) and owner.id == "session") or (
            isinstance(owner, ast.Attribute) and owner.attr == "session"
            and isinstance(owner.value, ast.Name) and owner.value.id == "self"
        ):
            used.add(node.attr)
    return used


def test_the_checker_sees_a_reach_into_the_cell() -> None:
    assert session_uses("def f(self):\n    self.session.cell.joint_positions()\n") == {"cell"}
    assert session_uses("session.status = 'x'\n") == {"status"}


def test_gui_code_uses_only_snapshot_events_and_commands() -> None:
    files = sorted(GUI_DIR.glob("*.py"))
    assert {f.name for f in files} >= {"app.py", "panels.py", "scene_view.py"}
    for path in files:
        source = path.read_text()
        extra = session_uses(source) - SESSION_API_FOR_THE_GUI
        assert not extra, f"{path.name} uses session.{sorted(extra)}"
        for word in (".cell", ".world", ".pipeline", "import sim", "from sim"):
            assert word not in source, f"{path.name} mentions {word!r}"


class GuardedSession:
    """Forwards the GUI's API to a session; records (and refuses) anything else."""

    def __init__(self, session: Session) -> None:
        object.__setattr__(self, "_session", session)
        object.__setattr__(self, "violations", [])

    def __getattr__(self, name: str) -> Any:
        if name not in SESSION_API_FOR_THE_GUI:
            self.violations.append(f"read {name}")
            raise AttributeError(f"the GUI asked the session for {name!r}")
        return getattr(object.__getattribute__(self, "_session"), name)

    def __setattr__(self, name: str, value: object) -> None:
        self.violations.append(f"write {name}")
        raise AttributeError(f"the GUI wrote session.{name}")


def test_the_guard_records_what_the_gui_must_not_use() -> None:
    guard = GuardedSession(cast(Session, object()))
    with pytest.raises(AttributeError):
        _ = guard.cell
    with pytest.raises(AttributeError):
        guard.status = "x"
    assert guard.violations == ["read cell", "write status"]


def wait_until(condition: Callable[[], bool], timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def selected_valid(session: Session) -> bool:
    grasp = session.snapshot().selected_grasp
    return grasp is not None and grasp.valid


def recorded_events(session: Session) -> list[str]:
    assert session.recorder is not None
    session.recorder.flush()
    return read_recording(session.recorder.path, allow_incomplete=True).events


@pytest.fixture()
def guarded(tmp_path: Path) -> Iterator[tuple[Session, GuardedSession, ConsoleGui]]:
    session = Session(SessionConfig(record_path=tmp_path / "gui.rrd"), cell=crafted_world())
    guard = GuardedSession(session)
    server, gui = serve(cast(Session, guard), host="127.0.0.1", port=0, verbose=False)
    try:
        yield session, guard, gui
    finally:
        gui.close()
        server.stop()
        session.close()


@pytest.mark.slow
def test_gui_drives_a_full_pick_through_snapshots_only(guarded: tuple[Session, GuardedSession, ConsoleGui]) -> None:
    session, guard, gui = guarded
    log = EventLog(session)
    assert gui.wait_drawn()

    gui.detect("red cube; blue ball")
    log.wait_for(GraspsPlanned)
    assert gui.wait_drawn()
    assert gui.camera_panel.detections.handle.value.startswith("#0")
    assert len(gui.scene_view.object_handles) == len(session.snapshot().detections) >= 2

    # Select the second detection from the list, then the first by a click on its pixels.
    gui.select_detection(1)
    assert log.wait_for(GraspsPlanned, 2).detection == 1
    ys, xs = np.nonzero(session.snapshot().detections[0].proposal.mask)
    gui.select_at_pixel(float(xs[len(xs) // 2]), float(ys[len(ys) // 2]))
    assert log.wait_for(GraspsPlanned, 3).detection == 0

    index = next(i for i, g in enumerate(session.snapshot().grasps) if g.valid)
    gui.select_grasp(index)
    log.wait_for(GraspSelected)
    assert gui.wait_drawn()
    assert gui.grasp_panel.grasps.chosen() == index

    # The gizmo: sink the grasp into the table (refused), then back (valid again), then let go.
    grasp = session.snapshot().selected_grasp
    assert grasp is not None
    sunk = grasp.pose.copy()
    sunk[2, 3] -= 0.08
    gui._on_gizmo("start", grasp.pose)
    gui._on_gizmo("update", sunk)
    wait_until(lambda: not selected_valid(session))
    gui._on_gizmo("end", grasp.pose)
    wait_until(lambda: selected_valid(session) and any("adjust grasp" in t for t in recorded_events(session)))
    assert gui.wait_drawn()
    assert any(not e.valid for e in log.of(GraspAdjusted))

    gizmo = gui.scene_view.gizmo_handle
    assert gizmo is not None and gizmo.visible
    gui.execute()
    wait_until(lambda: not gizmo.visible)  # no adjusting (nor redrawing its handles) while the arm moves
    finished = log.wait_for(PickFinished, timeout_s=120)
    assert finished.success
    assert gui.wait_drawn()
    after = gui.scene_view.gizmo_handle
    assert after is None or after.visible
    gui.reset()
    log.wait_for(SceneChanged, timeout_s=120)
    assert gui.wait_drawn()
    assert "New scene" in gui.status_panel.status.content
    assert "| 0 |" in gui.episodes_panel.table.content

    assert guard.violations == []
    assert "Internal error" not in gui.status_panel.status.content


class Calls:
    """Counts the calls of one method of an object (and still makes them)."""

    def __init__(self, owner: object, name: str) -> None:
        self.count = 0
        original = getattr(owner, name)

        def counted(*args: Any, **kwargs: Any) -> Any:
            self.count += 1
            return original(*args, **kwargs)

        setattr(owner, name, counted)


@pytest.mark.slow
def test_drawing_is_incremental(guarded: tuple[Session, GuardedSession, ConsoleGui]) -> None:
    """A Detect on an unchanged scene re-sends the overlay, boxes and grasps, never the cloud; a
    colour toggle sends the colours alone; the refused grasps and the help follow their toggles."""
    session, _, gui = guarded
    log = EventLog(session)
    assert gui.wait_drawn()
    view = gui.scene_view
    clouds = Calls(view.scene, "add_point_cloud")

    gui.detect("red cube")
    log.wait_for(GraspsPlanned)
    assert gui.wait_drawn()
    first_clouds = clouds.count
    gui.draw_stats(reset=True)
    gui.detect("blue ball")
    log.wait_for(GraspsPlanned, 2)
    assert gui.wait_drawn()
    assert clouds.count == first_clouds, "the unchanged cloud was sent again"
    # The drawing thread's own account of this Detect: the parts a Detect changes, each timed.
    stats = gui.draw_stats(reset=True)
    assert {"status", "lists", "camera", "objects", "grasps"} <= set(stats)
    assert all(s["count"] >= 1 for s in stats.values()), "a part in the stats was drawn"
    assert stats["camera"]["mean_ms"] > 0  # an image is annotated and encoded: never free
    assert "robot" not in stats, "a Detect does not move the arm"
    assert gui.draw_stats() == {}, "reset starts the count again"
    assert view.cloud_handle is not None
    rgb = np.asarray(view.cloud_handle.colors).copy()

    gui.set_cloud_colours("segments")
    assert gui.wait_drawn()
    assert clouds.count == first_clouds  # same node, new colours
    segments = np.asarray(view.cloud_handle.colors)
    assert not np.array_equal(rgb, segments)
    assert gui.view_panel.colours.value == "Object colours"
    gui.toggle_cloud_colours()
    assert gui.wait_drawn() and np.array_equal(np.asarray(view.cloud_handle.colors), rgb)

    gui.toggle_refused()
    assert gui.wait_drawn() and gui.view_panel.refused.value
    refused = view.grasp_handles.get("refused")
    assert refused is None or refused.visible
    assert set(gui.shortcuts.commands) == {"X", "escape", "C", "G", "V", "H", "O"}
    assert gui.help_panel.text.visible
    gui.toggle_help()
    assert not gui.help_panel.text.visible
