"""Checked motions in a recording: the whole plan and the verdict go in on the step timeline, the
planned joints on the pick's sim time, and they read back as they went in."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from console.snapshot import MotionPreview
from recordings import SessionRecorder, paths, read_motions, read_recording, summarize_recording
from tests.support.motions import PANDA_ARM_JOINTS, REFUSAL, SEGMENT_PHASES, clear_check, refused_check


def test_motions_round_trip_with_their_verdicts(tmp_path: Path) -> None:
    path = tmp_path / "motions.rrd"
    clear, refused = clear_check(), refused_check()
    clear_preview = MotionPreview.of(clear, 2)
    with SessionRecorder(path) as recorder:
        recorder.log_motion(clear.to_dict() | {"grasp_index": 2}, clear_preview.verdict, ok=True)
        recorder.log_motion(refused.to_dict() | {"grasp_index": 5}, f"Motion refused: {REFUSAL}", ok=False)
        recorder.log_planned_joints(PANDA_ARM_JOINTS, clear_preview.times_s, clear_preview.positions,
                                    start_sim_time_s=12.5)
    recording = read_recording(path)
    first, second = read_motions(recording)

    assert first.ok and first.grasp_index == 2 and first.kind is None
    assert first.verdict == clear_preview.verdict and "clear" in first.verdict
    assert second.verdict == f"Motion refused: {REFUSAL}"
    assert not second.ok and second.reason == REFUSAL and second.kind == "refused_by_check" and second.phase == "carry"
    assert second.grasp_index == 5
    motion = clear.motion
    assert motion is not None
    assert first.joint_names == PANDA_ARM_JOINTS
    assert tuple(s.phase for s in first.segments) == SEGMENT_PHASES
    assert (first.close_after, first.open_after) == (motion.close_after, motion.open_after)
    assert first.duration_s == pytest.approx(motion.duration_s)
    for recorded, planned in zip(first.segments, motion.segments, strict=True):
        assert recorded.kind == planned.kind and recorded.label == planned.label
        np.testing.assert_allclose(recorded.trajectory.times_s, planned.trajectory.times_s)
        np.testing.assert_allclose(recorded.trajectory.positions, planned.trajectory.positions)
        np.testing.assert_allclose(recorded.trajectory.velocities, planned.trajectory.velocities)
    times, positions = first.samples()
    assert positions.shape == (sum(len(s.trajectory.times_s) for s in motion.segments), 7)
    assert times[-1] == pytest.approx(motion.duration_s)

    assert recording.verdicts == [first.verdict, second.verdict]
    assert "sim_time" in recording.timelines
    for name in PANDA_ARM_JOINTS:  # every planned sample, beside the executed joints
        assert recording.rows_per_entity[paths.planned_joint_entity(name)] >= len(clear_preview.times_s)
    summary = summarize_recording(recording, verbose=True)
    assert "2 checked motion(s) (1 refused)" in summary
    assert f"grasp #5: Motion refused: {REFUSAL}" in summary


def test_planned_joints_must_match_their_names(tmp_path: Path) -> None:
    preview = MotionPreview.of(clear_check(), 0)
    with SessionRecorder(tmp_path / "bad.rrd") as recorder, pytest.raises(ValueError, match="joint names"):
        recorder.log_planned_joints(PANDA_ARM_JOINTS[:3], preview.times_s, preview.positions, start_sim_time_s=0.0)
