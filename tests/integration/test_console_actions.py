"""Every operator action of the complete console, headless: several queries, history, selection by
pixel, grasp adjustment (valid -> refused -> valid), stop, episodes in the recording."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from console import Session, SessionConfig, SessionError
from console.events import PhaseStarted, SessionEvent
from console.gui.scene_view import pixel_from_click
from recordings import read_episodes, read_recording
from tests.support.cells import crafted_world, hold_execution


@pytest.fixture()
def session(tmp_path: Path) -> Iterator[Session]:
    s = Session(SessionConfig(record_path=tmp_path / "actions.rrd"), cell=crafted_world())
    yield s
    s.close()


def test_several_queries_at_once_share_one_frame(session: Session) -> None:
    result = session.detect("red cube; blue ball")
    queries = {d.query for d in result.detections}
    assert {"red cube", "blue ball"} <= queries
    assert result.parse.target_phrase == "red cube ; blue ball"
    scores = [d.score for d in result.detections]
    assert scores == sorted(scores, reverse=True)
    with pytest.raises(SessionError, match="Too many queries"):
        session.detect("; ".join(["cube"] * 9))


def test_history_is_most_recent_first_without_duplicates(session: Session) -> None:
    for query in ("red cube", "blue ball", "red cube"):
        session.detect(query)
    assert session.query_history[:2] == ["red cube", "blue ball"]


def test_select_detection_by_pixel(session: Session) -> None:
    result = session.detect("red cube; blue ball")
    target = result.detections[1]
    ys, xs = np.nonzero(target.proposal.mask)
    session.select_detection_at_pixel(float(xs[len(xs) // 2]), float(ys[len(ys) // 2]))
    assert session.selected_detection is target
    with pytest.raises(SessionError, match="No detection at pixel"):
        session.select_detection_at_pixel(2.0, 470.0)


def test_click_ray_maps_back_to_the_pixel() -> None:
    # A ray from the camera centre through pixel (400, 120) must land on that pixel.
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = np.array([[0.0, -1.0, 0.0], [-0.6, 0.0, -0.8], [0.8, 0.0, -0.6]]).T
    cam_to_world[:3, 3] = [0.9, 0.0, 0.8]
    fx = fy = 460.0
    cx, cy = 319.5, 239.5
    direction_cam = np.array([(400 - cx) / fx, (120 - cy) / fy, 1.0])
    direction_world = cam_to_world[:3, :3] @ direction_cam
    origin_world = cam_to_world[:3, 3] - 0.5 * direction_world  # a viewer standing behind the camera
    pixel = pixel_from_click(cam_to_world, fx, fy, cx, cy, origin_world, direction_world)
    assert pixel == pytest.approx((400.0, 120.0), abs=1e-6)
    assert pixel_from_click(cam_to_world, fx, fy, cx, cy, origin_world, -direction_world) is None


def test_adjust_grasp_turns_invalid_and_back(session: Session, tmp_path: Path) -> None:
    session.detect("red cube")
    index = next(i for i, g in enumerate(session.grasps) if g.valid)
    original = session.select_grasp(index)
    sunk = original.pose.copy()
    sunk[2, 3] -= 0.08  # fingertips 8 cm lower: through the table
    refused = session.adjust_grasp(sunk)
    assert not refused.valid and refused.refusal
    assert session.selected_grasp is refused and session.grasps[index] is refused
    with pytest.raises(SessionError, match="Grasp refused"):
        session.execute()
    back = session.adjust_grasp(original.pose)
    assert back.valid
    assert back.score == pytest.approx(original.score, abs=1e-6)
    events = read_recording_events(session)
    assert any("adjust grasp" in e and "refused" in e for e in events)
    with pytest.raises(SessionError, match="finite 4x4"):
        session.adjust_grasp(np.full((4, 4), np.nan))


def read_recording_events(session: Session) -> list[str]:
    assert session.recorder is not None
    session.recorder.flush()
    return read_recording(session.recorder.path, allow_incomplete=True).events


def test_adjust_without_selection_is_refused(session: Session) -> None:
    with pytest.raises(SessionError, match="Select a grasp"):
        session.adjust_grasp(np.eye(4))


@pytest.mark.slow
def test_stop_ends_execution_with_a_reason_and_episodes_are_recorded(session: Session, tmp_path: Path) -> None:
    session.detect("blue ball")
    session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
    phases: list[str] = []

    def stop_on_lift(event: SessionEvent) -> None:
        if isinstance(event, PhaseStarted):
            phases.append(event.phase)
            if event.phase == "lift":
                threading.Thread(target=session.stop).start()

    unsubscribe = session.subscribe(stop_on_lift)
    outcome = session.execute()
    unsubscribe()
    assert not outcome.success and "stopped" in outcome.reason
    assert outcome.failed_phase in ("lift", "carry")
    assert session.busy is None
    # A stop leaves the arm where it stopped (still holding the ball); the operator resets the cell,
    # and the recording goes on: the stopped pick is an episode too, then a full pick succeeds.
    session.reset()
    session.detect("red cube")
    session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
    assert session.execute().success
    session.close()
    episodes = read_episodes(tmp_path / "actions.rrd")
    assert [e.index for e in episodes] == [0, 1]
    assert episodes[0].query == "blue ball" and not episodes[0].success and "stopped" in episodes[0].reason
    assert episodes[0].failure == "stopped" and episodes[1].failure is None
    assert episodes[1].query == "red cube" and episodes[1].success
    assert "red_cube" in episodes[1].object_label
    assert episodes[1].detect_ms > 0 and episodes[1].execute_wall_s > 0


def test_a_second_execute_while_one_runs_is_refused(session: Session) -> None:
    session.detect("red cube")
    session.select_grasp(next(i for i, g in enumerate(session.grasps) if g.valid))
    entered, release = hold_execution(session)
    outcomes = []
    worker = threading.Thread(target=lambda: outcomes.append(session.execute()))
    worker.start()
    try:
        assert entered.wait(30)
        with pytest.raises(SessionError, match="Busy"):
            session.execute()
        assert session.selected_grasp is not None
        with pytest.raises(SessionError, match="Busy"):
            session.adjust_grasp(session.selected_grasp.pose)
    finally:
        release.set()
        worker.join(60)
    assert len(outcomes) == 1 and outcomes[0].success
    assert len(session.episodes) == 1


def test_in_the_tray_is_resolved_against_the_sim_tray(session: Session) -> None:
    # The session hands the world's tray to the detector: the relation is resolved (nothing is in the
    # tray, so nothing matches), not left "unresolved" for want of a region.
    result = session.detect("red cube in the tray")
    assert not result.detections
    notes = " ".join(result.relation_notes)
    assert "tray" in notes and "unresolved" not in notes, notes
