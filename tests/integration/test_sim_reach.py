"""Kinematic reachability as the grasp planner sees it, from the motion stack: IK on the arm's URDF
(converges, within joint limits), the arm's clearance from the table and the tray, and an out-of-reach
object refused by the planner."""

from __future__ import annotations

import numpy as np
import pytest

from core.geometry import pose_matrix, rotation_about_z
from manipulation import plan_grasps
from sim import SceneSpec, SimWorld
from tests.support.clouds import box_surface, table_points

DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def world():
    w = SimWorld(SceneSpec(seed=3, entries=("red_cube_small",)), use_egl=False)
    yield w
    w.close()


def test_top_down_pose_in_front_is_reachable(world):
    ok, why = world.reachability_check(pose_matrix([0.5, 0.0, 0.03], DOWN))
    assert ok and why == "reachable"


def test_pose_beyond_the_arm_is_refused_by_ik(world):
    before = world.joint_positions()
    ok, why = world.reachability_check(pose_matrix([1.3, 0.0, 0.03], DOWN))
    assert not ok and "out of reach" in why, why
    assert np.array_equal(before, world.joint_positions())  # the check leaves the sim untouched


def test_hand_over_the_tray_wall_is_refused_for_clearance(world):
    tray = world.tray_center
    # just outside the tray's -x wall, closing along x: the 20 cm hand body spans the wall
    pose = pose_matrix([tray[0] + 0.17, tray[1], 0.02], rotation_about_z(np.pi / 2) @ DOWN)
    ok, why = world.reachability_check(pose)
    assert not ok and "tray" in why, why


def test_low_side_grasp_refused_when_the_arm_would_touch_the_table(world):
    # a horizontal approach toward +x at 1.5 cm: the wrist has to dip to the table
    rot = np.column_stack([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    ok, why = world.reachability_check(pose_matrix([0.35, 0.0, 0.015], rot))
    assert not ok and ("table" in why or "out of reach" in why), why


def test_planner_refuses_an_unreachable_object_with_the_ik_reason(world):
    far = box_surface([0.95, 0.0, 0.025], 0.05)  # inside the default workspace box, beyond reach
    grasps = plan_grasps(far, table_points(center=(0.95, 0.0)), 0.0, reachability=world.reachability_check)
    assert grasps and not any(g.valid for g in grasps)
    asked = [g for g in grasps if g.score_parts["reach"] == 0.0]
    assert asked and all("out of reach" in str(g.refusal) for g in asked)
    near = box_surface([0.5, 0.0, 0.025], 0.05)
    best = plan_grasps(near, table_points(), 0.0, reachability=world.reachability_check)[0]
    assert best.valid and best.score_parts["reach"] == 1.0
