"""The selected grasp's motion preview in the session: planned and checked off the caller's thread
when a grasp becomes selected, superseded by a newer selection, discarded by Stop; its verdict on
the status line; Execute runs exactly that checked motion, or refuses a refused one; the recording
keeps the plan and the verdict."""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from console import Session, SessionError
from console.events import MotionChecked
from core.cell import PickOutcome
from pipeline.motion import MotionCheck
from recordings import paths, read_motions, read_recording, verify_recording
from tests.integration.test_console_events import EventLog
from tests.support.cells import hold_call
from tests.support.motions import REFUSAL, refused_check


def spy_execute(session: Session, *, run: bool) -> list[MotionCheck | None]:
    """Record the ``check`` each pipeline.execute gets; run=False answers with a failed outcome
    instead of moving the arm (for the tests about what Execute passes, not what the arm does)."""
    checks: list[MotionCheck | None] = []
    original = session.pipeline.execute

    def execute(plan: Any, target: Any, **kwargs: Any) -> PickOutcome:
        checks.append(kwargs.get("check"))
        if run:
            return original(plan, target, **kwargs)
        return PickOutcome(success=False, grasped=False, held_after_carry=False, in_tray=False,
                           failed_phase="approach", reason="not run by this test", failure="stopped")

    session.pipeline.execute = execute  # type: ignore[method-assign]
    return checks


def detect_and_preview(session: Session, query: str = "red cube") -> None:
    session.detect(query)
    assert session.wait_for_motion(60), "the motion preview never finished"


def test_the_auto_selected_grasp_is_previewed_run_and_recorded(crafted_session: Session, tmp_recording: Path) -> None:
    session = crafted_session
    log = EventLog(session)
    checks = spy_execute(session, run=True)
    detect_and_preview(session)
    snapshot = session.snapshot()
    preview = snapshot.motion
    assert preview is not None, snapshot.status
    assert preview.grasp_index == snapshot.selected_grasp_index and preview.ok, preview.reason
    assert preview.has_samples and preview.positions.shape == (len(preview.times_s), 7)
    assert preview.joint_names == snapshot.joint_names[:7]
    assert set(preview.phases) >= {"approach", "lift", "carry", "place", "retreat"}
    assert not snapshot.motion_planning
    assert f"{preview.verdict}." in snapshot.status and not snapshot.status_is_error
    assert "Motion planned and checked" in preview.verdict
    verdict = log.wait_for(MotionChecked)
    assert verdict.ok and verdict.grasp == preview.grasp_index and verdict.message == snapshot.status

    outcome = session.execute()
    assert outcome.success, outcome.reason
    (check,) = checks
    assert check is not None and check.ok and check.motion is not None
    assert check.motion.duration_s == pytest.approx(preview.duration_s)
    assert session.snapshot().motion is None  # the pick cleared the selection, and its preview with it

    session.close()
    verify_recording(tmp_recording)
    recording = read_recording(tmp_recording)
    recorded = read_motions(recording)[-1]
    assert recorded.ok and recorded.grasp_index == preview.grasp_index and recorded.verdict == preview.verdict
    assert recorded.duration_s == pytest.approx(preview.duration_s)
    for planned, segment in zip(recorded.segments, check.motion.segments, strict=True):
        assert planned.phase == segment.phase
        np.testing.assert_allclose(planned.trajectory.positions, segment.trajectory.positions)
    for name in preview.joint_names:  # the planned joints beside the executed ones, on sim time
        assert recording.rows_per_entity[paths.planned_joint_entity(name)] >= len(preview.times_s)
        assert recording.rows_per_entity[paths.joint_entity(name)] > 0


def test_a_refused_motion_blocks_execute_with_its_reason(crafted_session: Session) -> None:
    session = crafted_session
    session.pipeline.plan_motion = lambda plan, target: refused_check()  # type: ignore[method-assign]
    calls = spy_execute(session, run=False)
    detect_and_preview(session)
    snapshot = session.snapshot()
    assert snapshot.motion is not None and not snapshot.motion.ok
    assert f"Motion refused: {REFUSAL}" in snapshot.status and snapshot.status_is_error
    with pytest.raises(SessionError, match=f"Motion refused: {REFUSAL}"):
        session.execute()
    assert not calls and not session.snapshot().episodes  # nothing moved
    assert session.snapshot().status_is_error


def test_a_newer_selection_supersedes_the_motion_being_planned(crafted_session: Session) -> None:
    session = crafted_session
    log = EventLog(session)
    entered, release = hold_call(session.pipeline, "plan_motion")  # holds the first preview only
    worker = threading.Thread(target=session.detect, args=("red cube",))
    worker.start()
    try:
        assert entered.wait(60), session.status
        first = session.snapshot().selected_grasp_index
        assert first is not None and session.snapshot().motion_planning
        other = next(i for i in range(len(session.grasps)) if i != first)
        session.select_grasp(other)
    finally:
        release.set()
        worker.join(60)
    assert session.wait_for_motion(60)
    snapshot = session.snapshot()
    assert all(event.grasp == other for event in log.of(MotionChecked)), "a superseded verdict was published"
    if snapshot.grasps[other].valid:
        assert snapshot.motion is not None and snapshot.motion.grasp_index == other
    else:
        assert snapshot.motion is None and not snapshot.motion_planning  # a refused grasp has no motion


def test_stop_discards_the_motion_being_planned(crafted_session: Session) -> None:
    session = crafted_session
    entered, release = hold_call(session.pipeline, "plan_motion")
    worker = threading.Thread(target=session.detect, args=("red cube",))
    worker.start()
    try:
        assert entered.wait(60), session.status
        session.stop()
        assert "motion planning will be discarded" in session.status
    finally:
        release.set()
        worker.join(60)
    assert session.wait_for_motion(60)
    snapshot = session.snapshot()
    assert snapshot.motion is None and not snapshot.motion_planning
    assert "motion planning was cancelled by Stop" in snapshot.status and snapshot.status_is_error
    # Selecting the grasp again plans its preview again.
    assert snapshot.selected_grasp_index is not None
    session.select_grasp(snapshot.selected_grasp_index)
    assert session.wait_for_motion(60)
    assert session.snapshot().motion is not None


def test_execute_passes_the_check_only_when_it_is_the_selected_grasps(crafted_session: Session) -> None:
    session = crafted_session
    calls = spy_execute(session, run=False)
    detect_and_preview(session)
    grasp = session.snapshot().selected_grasp
    assert grasp is not None and session.snapshot().motion is not None
    # A drag moves the grasp: its old preview no longer applies, and none is planned until it ends.
    session.adjust_grasp(grasp.pose, log=False)
    snapshot = session.snapshot()
    assert snapshot.motion is None and not snapshot.motion_planning
    session.execute()
    assert calls == [None]  # the pipeline plans and checks the motion itself

    detect_and_preview(session)
    grasp = session.snapshot().selected_grasp
    assert grasp is not None
    session.adjust_grasp(grasp.pose, log=False)
    session.log_adjustment(grasp.pose)  # the drag's end: the grasp where it was left is previewed
    assert session.wait_for_motion(60)
    preview = session.snapshot().motion
    assert preview is not None and preview.ok
    session.execute()
    check = calls[-1]
    assert check is not None and check.motion is not None
    assert check.motion.duration_s == pytest.approx(preview.duration_s)
