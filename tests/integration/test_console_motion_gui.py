"""The motion preview in the GUI (no browser): the ghost arm and the Motion panel follow the
session's preview, scrubbing and Play pose the ghost, and the fixtures drawn are the cell's own."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from types import MappingProxyType
from typing import cast

import numpy as np
import pytest
import viser

from console import Session, SessionConfig
from console.events import MotionChecked
from console.gui import ConsoleGui, serve
from console.gui.scene_view import SceneView
from tests.integration.test_console_events import EventLog
from tests.integration.test_console_gui import GuardedSession, wait_until
from tests.support.cells import crafted_world
from tests.support.motions import REFUSAL, refused_check


@pytest.fixture()
def guarded(tmp_path: Path) -> Iterator[tuple[Session, GuardedSession, ConsoleGui, viser.ViserServer]]:
    session = Session(SessionConfig(record_path=tmp_path / "gui.rrd"), cell=crafted_world())
    guard = GuardedSession(session)
    server, gui = serve(cast(Session, guard), host="127.0.0.1", port=0, verbose=False, warm=False)
    try:
        yield session, guard, gui, server
    finally:
        gui.close()
        server.stop()
        session.close()


def node(server: viser.ViserServer, name: str) -> viser.SceneNodeHandle | None:
    return server.scene._handle_from_node_name.get(name)


def ghost_pose(server: viser.ViserServer) -> list[tuple[float, ...]]:
    """The ghost's joint frames' rotations: what posing it changes."""
    frames = [h for n, h in server.scene._handle_from_node_name.items() if n.startswith("/world/ghost/")]
    return [tuple(np.round(np.asarray(h.wxyz), 6)) for h in frames]


def test_the_ghost_and_the_motion_panel_follow_the_preview(guarded) -> None:
    session, guard, gui, server = guarded
    log = EventLog(session)
    assert gui.wait_drawn()
    ghost = node(server, "/world/ghost")
    assert ghost is not None and not ghost.visible, "no preview yet: no ghost"
    assert not gui.motion_panel.folder.visible

    gui.detect("red cube")
    log.wait_for(MotionChecked, timeout_s=120)
    assert gui.wait_drawn()
    preview = session.snapshot().motion
    assert preview is not None and preview.ok
    assert ghost.visible and gui.motion_panel.folder.visible
    assert preview.verdict in gui.motion_panel.verdict.content
    assert gui.motion_panel.time.max == pytest.approx(round(preview.duration_s, 2))
    assert gui.motion_panel.time.value == pytest.approx(round(preview.focus_time_s, 2))
    assert not gui.motion_panel.time.disabled and not gui.motion_panel.play_button.disabled

    at_focus = ghost_pose(server)
    gui.scrub_motion(0.0)
    assert gui.wait_drawn()
    assert ghost_pose(server) != at_focus, "scrubbing moves the ghost"
    assert gui.motion_panel.caption.content.startswith("t = 0.00 s")

    gui.play_motion()
    wait_until(lambda: gui.motion_panel.time.value > 0.2, timeout_s=20)
    assert gui.motion_playing and gui.motion_panel.play_button.disabled
    # A new selection is a new preview: the playing one stops.
    other = next(i for i, g in enumerate(session.snapshot().grasps) if i != preview.grasp_index)
    gui.select_grasp(other)
    wait_until(lambda: not gui.motion_playing, timeout_s=30)
    assert session.wait_for_motion(60) and gui.wait_drawn()
    assert guard.violations == []


def test_a_refused_motion_is_shown_refused(guarded) -> None:
    session, _, gui, server = guarded
    session.pipeline.plan_motion = lambda plan, target: refused_check()  # type: ignore[method-assign]
    log = EventLog(session)
    gui.detect("red cube")
    log.wait_for(MotionChecked, timeout_s=120)
    assert gui.wait_drawn()
    content = gui.motion_panel.verdict.content
    assert "**Refused**" in content and REFUSAL in content
    assert "Error:" in gui.status_panel.status.content and REFUSAL in gui.status_panel.status.content
    ghost = node(server, "/world/ghost")
    assert ghost is not None and ghost.visible  # where it would go wrong, in the carry
    assert "carry" in gui.motion_panel.caption.content
    gui.execute()
    wait_until(lambda: "Motion refused" in session.status and session.busy is None)
    assert not session.snapshot().episodes


def test_fixtures_are_the_cells_own(guarded) -> None:
    session, _, gui, server = guarded
    assert gui.wait_drawn()
    snapshot = session.snapshot()
    assert {f.name for f in snapshot.fixtures} >= {"table", "tray/floor"}
    drawn = {n for n in server.scene._handle_from_node_name if n.startswith("/world/fixtures/")}
    for fixture in snapshot.fixtures:
        box = node(server, f"/world/fixtures/{fixture.name}")
        assert box is not None, f"{fixture.name} not drawn ({sorted(drawn)})"
        np.testing.assert_allclose(np.asarray(box.position)[:2], fixture.center[:2], atol=1e-6)
    # A cell that knows no fixtures (and names no regions) gets none drawn: no guessed table.
    view: SceneView = gui.scene_view
    bare = dataclasses.replace(snapshot, fixtures=(), regions=MappingProxyType({}))
    assert view.draw_fixtures(bare)
    left = {n for n in server.scene._handle_from_node_name if n.startswith("/world/fixtures/")} & drawn
    assert not {f"/world/fixtures/{f.name}" for f in snapshot.fixtures} & left, sorted(left)
