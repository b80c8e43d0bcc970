"""Headless Session: the full loop on a seeded scene, bad input, busy rules, and the recording."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from console import Session, SessionConfig, SessionError
from console.events import DetectionsFound
from core.frames import RGBDFrame
from core.geometry import pose_matrix
from manipulation import rescore
from recordings import read_recording, verify_recording
from sim import SimWorld
from tests.support.cells import crafted_world, hold_call


@pytest.fixture()
def session(tmp_path: Path) -> Iterator[Session]:
    s = Session(SessionConfig(record_path=tmp_path / "session.rrd"), cell=crafted_world())
    yield s
    s.close()


def sim_of(session: Session) -> SimWorld:
    """The session's cell as the sim it is here (for ground truth the WorkCell interface does not give)."""
    assert isinstance(session.cell, SimWorld)
    return session.cell


def frame_of(session: Session) -> RGBDFrame:
    assert session.frame is not None
    return session.frame


def target_of(session: Session, category: str) -> int:
    return next(o.object_id for o in sim_of(session).objects if o.entry.category == category)


@pytest.mark.slow
def test_full_loop_picks_into_tray_and_records(session: Session, tmp_path: Path) -> None:
    events: list[str] = []
    session.subscribe(lambda e: events.append(e.kind))
    result = session.detect("the red cube")
    assert result.detections, session.status
    truth = frame_of(session).segmentation == target_of(session, "cube")
    top_mask = result.detections[0].proposal.mask
    assert (top_mask & truth).sum() / (top_mask | truth).sum() >= 0.5
    assert session.grasps, "grasps are planned for the auto-selected best detection"
    index = next(i for i, g in enumerate(session.grasps) if g.valid)
    session.select_grasp(index)
    outcome = session.execute()
    assert outcome.success, outcome.reason
    assert outcome.in_tray and outcome.grasped
    assert "phase" in events and "outcome" in events
    # The world agrees with the outcome: the cube now rests inside the tray footprint.
    world = sim_of(session)
    cube_pos = world.object_pose(target_of(session, "cube"))[:3, 3]
    half = np.asarray(world.tray_inner_extents)[:2] / 2
    assert np.all(np.abs(cube_pos[:2] - world.tray_center[:2]) <= half + 0.01)

    session.close()
    path = tmp_path / "session.rrd"
    verify_recording(path)
    recording = read_recording(path)
    assert any("red cube" in t for t in recording.texts["session/query"])
    assert any("select grasp" in t for t in recording.texts["session/events"])
    assert recording.texts["session/outcome"] and '"success": true' in recording.texts["session/outcome"][-1]
    assert "world/camera/image/detections" in recording.entity_paths
    assert "world/grasps/chosen" in recording.entity_paths
    assert any(p.startswith("world/robot/joints/") for p in recording.entity_paths)


def test_empty_and_huge_queries_are_refused_and_session_keeps_working(session: Session) -> None:
    with pytest.raises(SessionError, match=r"(?i)empty"):
        session.detect("   ")
    with pytest.raises(SessionError, match=r"(?i)too long|characters"):
        session.detect("x" * 10_000)
    assert session.busy is None
    result = session.detect("blue ball")
    assert result.detections


def test_a_query_naming_an_unknown_kind_of_object_says_what_is_known(session: Session) -> None:
    with pytest.raises(SessionError, match="don't know what a 'giraffe") as refused:
        session.detect("a purple giraffe wearing a hat")
    assert "mug" in str(refused.value) and "by its colour" in str(refused.value)
    assert "giraffe" in session.status
    assert session.detect("red cube").detections, "the session keeps working after the refusal"


def test_threshold_one_matches_nothing_with_clear_status(tmp_path: Path) -> None:
    s = Session(SessionConfig(threshold=1.0, record=False), cell=crafted_world())
    try:
        result = s.detect("red cube")
        assert result.detections == []
        assert "Nothing matches 'red cube'" in s.status and "threshold 1.00" in s.status
        assert "Closest: " in s.status and result.closest and result.closest_text() in s.status
        with pytest.raises(SessionError, match="Nothing selected"):
            s.execute()
    finally:
        s.close()


def test_execute_with_nothing_selected(session: Session) -> None:
    with pytest.raises(SessionError, match="Nothing selected"):
        session.execute()
    assert session.busy is None


def test_detect_selects_the_best_valid_grasp_so_execute_follows(session: Session) -> None:
    session.detect("red cube")
    valid = [i for i, g in enumerate(session.grasps) if g.valid]
    assert valid, "the crafted red cube has valid grasps"
    best = max(valid, key=lambda i: session.grasps[i].score)
    assert session.selected_grasp_index == best and session.selected_grasp is session.grasps[best]
    assert "Press Execute" in session.status
    session.select_grasp(valid[-1])  # the operator may still choose another
    assert session.selected_grasp_index == valid[-1]


def test_unreachable_grasp_is_refused_with_reason(session: Session) -> None:
    session.detect("red cube")
    detection = session.selected_detection
    assert detection is not None and session.result is not None
    far = pose_matrix([2.5, 0.0, 0.3], np.diag([1.0, -1.0, -1.0]))
    candidate = rescore(
        far,
        detection.proposal.points,
        session.result.scene_points,
        session.cell.table_height,
        reachability=session.cell.reachability_check,
    )
    assert not candidate.valid
    session.grasps.append(candidate)
    session.select_grasp(len(session.grasps) - 1)
    with pytest.raises(SessionError, match="Grasp refused"):
        session.execute()
    # The session still works after the refusal.
    assert session.select_grasp(0) is session.grasps[0]


def test_bad_selection_indices(session: Session) -> None:
    with pytest.raises(SessionError, match="No detections"):
        session.select_detection(0)
    with pytest.raises(SessionError, match="No grasp candidates"):
        session.select_grasp(0)
    session.detect("red cube")
    with pytest.raises(SessionError, match="does not exist"):
        session.select_detection(99)
    with pytest.raises(SessionError, match="does not exist"):
        session.select_grasp(999)


def test_second_long_command_is_refused_not_raced(session: Session) -> None:
    started, release = hold_call(session.detector, "detect")
    worker = threading.Thread(target=lambda: session.detect("red cube"))
    worker.start()
    assert started.wait(10)
    with pytest.raises(SessionError, match="Busy"):
        session.detect("blue ball")
    with pytest.raises(SessionError, match="Busy"):
        session.new_scene(5)
    release.set()
    worker.join(10)
    assert session.busy is None
    assert session.result is not None and session.result.parse.text == "red cube"


def test_new_scene_is_seeded(session: Session) -> None:
    session.new_scene(11)
    first = [(o.entry.name, tuple(np.round(o.pose[:3, 3], 4))) for o in sim_of(session).objects]
    frame_a = frame_of(session)
    session.new_scene(12)
    session.new_scene(11)
    again = [(o.entry.name, tuple(np.round(o.pose[:3, 3], 4))) for o in sim_of(session).objects]
    assert first == again
    frame_b = frame_of(session)
    assert frame_a.segmentation is not None and frame_b.segmentation is not None
    assert np.array_equal(frame_a.segmentation, frame_b.segmentation)
    assert np.array_equal(frame_a.depth, frame_b.depth, equal_nan=True)
    # llvmpipe's EGL rasteriser can leave a handful of pixels off by one (see test_sim_scene).
    diff = np.abs(frame_a.rgb.astype(np.int16) - frame_b.rgb.astype(np.int16)).max(axis=-1)
    assert (diff > 0).mean() < 1e-3
    with pytest.raises(SessionError, match="non-negative"):
        session.new_scene(-1)


def test_a_calibrated_camera_pose_reaches_every_cell_the_session_builds(tmp_path: Path) -> None:
    from core.camera_pose import CameraPose, utc_now_iso
    from sim.camera import CameraConfig, camera_pose

    believed = camera_pose(CameraConfig())
    believed[:3, 3] += (0.01, 0.02, -0.01)
    pose = CameraPose(setup="eye_to_hand", parent_frame="panda_link0", camera_in_parent=believed,
                      parent_in_world=np.eye(4), method="REPROJECTION", poses_used=12, calibrated_at=utc_now_iso())
    s = Session(SessionConfig(seed=3, num_objects=2, record=False), camera_pose=pose)
    try:
        np.testing.assert_allclose(frame_of(s).cam_to_world, believed)
        assert not np.allclose(sim_of(s).true_camera_pose, believed, atol=1e-3)
        s.new_scene(4)  # a new cell from the factory carries the same calibration
        np.testing.assert_allclose(frame_of(s).cam_to_world, believed)
        np.testing.assert_allclose(sim_of(s).render().cam_to_world, believed)
    finally:
        s.close()


def test_a_dim_camera_is_corrected_from_the_table_and_the_operator_is_told(tmp_path: Path) -> None:
    from dataclasses import replace

    from sim import CameraConfig, SceneSpec
    from tests.support.cells import crafted_entry_names

    names = crafted_entry_names()
    dim = SimWorld(SceneSpec(seed=3, num_objects=len(names), entries=names), camera=replace(CameraConfig(), exposure=0.5))
    s = Session(SessionConfig(record_path=tmp_path / "session.rrd"), cell=dim)
    said: list[str] = []
    s.subscribe(lambda e: said.append(e.message) if isinstance(e, DetectionsFound) else None)
    try:
        result = s.detect("the red cube")
        assert result.detections, s.status
        truth = frame_of(s).segmentation == target_of(s, "cube")
        top = result.detections[0].proposal.mask
        assert (top & truth).sum() / (top | truth).sum() >= 0.5
        assert result.white_balance_gains is not None
        np.testing.assert_allclose(result.white_balance_gains, 2.0, rtol=0.05)
        assert said and "Exposure corrected from the table: gains r " in said[-1]
    finally:
        s.close()
    recording = read_recording(tmp_path / "session.rrd")
    assert {f"session/scores/white_balance_gain_{c}" for c in "rgb"} <= recording.entity_paths
    dim_again = SimWorld(SceneSpec(seed=3, num_objects=len(names), entries=names), camera=replace(CameraConfig(), exposure=0.5))
    off = Session(SessionConfig(record=False, white_balance=False), cell=dim_again)  # pick-console --no-white-balance
    try:
        assert off.detect("the red cube").white_balance_gains is None
    finally:
        off.close()
