"""The Panda hand box model and its glyph."""

from __future__ import annotations

import numpy as np
import pytest

import manipulation
from core.geometry import pose_matrix, rotation_about_z
from manipulation import PandaGripper


def test_boxes_in_gripper_frame():
    g = PandaGripper()
    boxes = g.finger_boxes(np.eye(4), 0.06)
    assert len(boxes) == 3
    (cl, rl, el), (cr, _, _), (cp, _, ep) = boxes
    # fingers either side of the closing axis, pads ending at the fingertips, tip_offset past z=0
    assert cl[1] == pytest.approx(-(0.03 + g.finger_thickness / 2))
    assert cr[1] == pytest.approx(0.03 + g.finger_thickness / 2)
    assert cl[2] + el[2] / 2 == pytest.approx(g.tip_offset)
    assert g.pad_z_range() == pytest.approx((g.tip_offset - g.finger_depth, g.tip_offset))
    np.testing.assert_allclose(el, [g.finger_width, g.finger_thickness, g.finger_depth])
    # palm behind the fingers (toward -Z)
    assert cp[2] + ep[2] / 2 == pytest.approx(g.tip_offset - g.finger_depth)
    np.testing.assert_allclose(rl, np.eye(3))


def test_boxes_follow_pose_and_clamp_width():
    g = PandaGripper()
    R = rotation_about_z(np.pi / 2) @ np.diag([1.0, -1.0, -1.0])  # pointing down, yawed
    pose = pose_matrix([0.5, 0.1, 0.2], R)
    boxes = g.finger_boxes(pose, 0.5)  # clamped to max_width
    centers = np.array([b[0] for b in boxes])
    assert np.linalg.norm(centers[0] - centers[1]) == pytest.approx(g.max_width + g.finger_thickness)
    for _, rot, _ in boxes:
        np.testing.assert_allclose(rot, R)
    # palm is above the tips when approaching downward
    assert centers[2][2] > 0.2


def test_sweep_extends_backwards():
    g = PandaGripper()
    plain = g.local_boxes(0.05)
    swept = g.local_boxes(0.05, sweep=0.1)
    for (c0, e0), (c1, e1) in zip(plain, swept, strict=True):
        assert c1[2] + e1[2] / 2 == pytest.approx(c0[2] + e0[2] / 2)
        assert c1[2] - e1[2] / 2 == pytest.approx(c0[2] - e0[2] / 2 - 0.1)


def test_glyph_lines():
    g = PandaGripper()
    pose = pose_matrix([1.0, 2.0, 3.0])
    lines = g.glyph_lines(pose, 0.04)
    assert lines.shape == (4, 2, 3)
    # finger segments start at the tips (tip_offset along +Z), 2 cm either side of the centre along +Y
    np.testing.assert_allclose(lines[0, 0], [1.0, 1.98, 3.0 + g.tip_offset])
    np.testing.assert_allclose(lines[1, 0], [1.0, 2.02, 3.0 + g.tip_offset])
    assert lines[:, :, 2].max() == pytest.approx(3.0 + g.tip_offset)


def test_package_exports_and_no_sim_imports():
    for name in ("PandaGripper", "GraspPlanner", "plan_grasps", "rescore", "GraspPlannerConfig", "make_pick_plan",
                 "PlanError", "GraspCandidate", "PickPlan", "PICK_PHASES", "SCORE_PARTS", "DEFAULT_MIN_SCORE"):
        assert hasattr(manipulation, name)
    import subprocess
    import sys

    code = "import sys, manipulation; bad = {'pybullet', 'viser'} & set(sys.modules); print(sorted(bad))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
