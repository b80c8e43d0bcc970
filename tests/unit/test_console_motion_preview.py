"""The motion preview the snapshot carries: sampled from a checked motion, with each sample's phase
and gripper state, the verdict in words, and where the ghost is first shown."""

from __future__ import annotations

import numpy as np
import pytest

from console.snapshot import MotionPreview
from pipeline.motion import MotionCheck
from tests.support.motions import (
    CLOSE_AFTER,
    OPEN_AFTER,
    REFUSAL,
    SEGMENT_PHASES,
    clear_check,
    hand_motion,
    refused_check,
)


def test_a_clear_motion_is_sampled_with_phases_and_gripper() -> None:
    check = clear_check()
    motion = check.motion
    assert motion is not None
    preview = MotionPreview.of(check, 3, grasp_width=0.05, period_s=0.1)
    times, positions, segment_of = motion.timeline(0.1)
    assert preview.grasp_index == 3 and preview.ok and preview.kind is None
    assert preview.joint_names == motion.joint_names and len(preview.joint_names) == 7
    np.testing.assert_allclose(preview.times_s, times)
    np.testing.assert_allclose(preview.positions, positions)
    assert preview.positions.shape == (len(times), 7)
    assert np.all(np.diff(preview.times_s) >= 0.0)
    assert preview.duration_s == pytest.approx(motion.duration_s)
    assert preview.phases == tuple(SEGMENT_PHASES[i] for i in segment_of)
    closed = [CLOSE_AFTER < i <= OPEN_AFTER for i in segment_of]
    assert preview.gripper_closed.tolist() == closed
    assert preview.verdict == f"Motion planned and checked: {motion.duration_s:.1f} s, clear"
    for array in (preview.times_s, preview.positions, preview.gripper_closed):
        assert not array.flags.writeable


def test_scrubbing_interpolates_and_clamps() -> None:
    preview = MotionPreview.of(clear_check(), 0, period_s=0.1)
    start, end = preview.positions[0], preview.positions[-1]
    np.testing.assert_allclose(preview.positions_at(-1.0), start)
    np.testing.assert_allclose(preview.positions_at(preview.duration_s + 5.0), end)
    # Each segment moves joint 1 by 0.1 rad at constant speed over 0.5 s: 0.25 s in, it is half way.
    assert preview.positions_at(0.25)[0] == pytest.approx(start[0] + 0.05, abs=1e-9)
    assert preview.phase_at(0.1) == "approach" and preview.phase_at(1.2) == "lift"
    assert not preview.closed_at(0.5) and preview.closed_at(1.25) and not preview.closed_at(2.9)


def test_the_ghost_is_first_shown_where_it_matters() -> None:
    clear = MotionPreview.of(clear_check(), 0, period_s=0.1)
    # The grasp: the end of the approach, the fingers still open.
    assert clear.focus_time_s == pytest.approx(1.0, abs=1e-5)
    assert clear.phase_at(clear.focus_time_s) == "approach" and not clear.closed_at(clear.focus_time_s)
    refused = MotionPreview.of(refused_check(phase="carry"), 0, period_s=0.1)
    assert not refused.ok and refused.kind == "refused_by_check" and refused.phase == "carry"
    assert refused.verdict == f"Motion refused: {REFUSAL}"
    assert refused.phase_at(refused.focus_time_s) == "carry"  # the middle of the phase that is refused


def test_a_motion_that_was_not_found_has_no_samples() -> None:
    check = MotionCheck(None, False, "no collision-free path to the pre-grasp pose", kind="no_motion", phase="approach")
    preview = MotionPreview.of(check, 1)
    assert not preview.has_samples and not preview.ok and preview.duration_s == 0.0
    assert preview.verdict == "Motion refused: no collision-free path to the pre-grasp pose"
    assert preview.focus_time_s == 0.0
    with pytest.raises(ValueError, match="no samples"):
        preview.positions_at(0.0)


def test_the_preview_is_frozen() -> None:
    preview = MotionPreview.of(clear_check(hand_motion()), 0)
    with pytest.raises(AttributeError):
        preview.ok = False  # type: ignore[misc]
