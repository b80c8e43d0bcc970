"""The pipeline's motion on the sim: a planned grasp's motion passes the twin and picks; a crafted
motion into the tray wall is refused by the twin with the reason, and the arm never moves."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.trajectory import PickMotion
from manipulation.motion import CollisionScene, PickMotionPlanner, RobotModel
from pipeline import PickPipeline
from sim import SceneSpec, SimWorld


@pytest.fixture()
def world():
    w = SimWorld(SceneSpec(seed=3, entries=("red_cube_small", "blue_box_medium")), use_egl=False)
    yield w
    w.close()


def _target(pipeline: PickPipeline, world: SimWorld):
    frame = world.render()
    assert frame.segmentation is not None
    return frame, pipeline.target_from_mask(frame, frame.segmentation == 0, label="red cube")


def _blind_to_the_tray(world: SimWorld, plan, q_now) -> PickMotion:
    robot = RobotModel(world.describe_arm())
    fixtures = [f for f in world.fixtures() if not f.name.startswith("tray")]
    return PickMotionPlanner(robot, CollisionScene(robot, fixtures, table_height=world.table_height)).plan(plan, q_now)


@pytest.mark.slow
def test_a_planned_motion_passes_the_twin_and_picks(world: SimWorld) -> None:
    pipeline = PickPipeline(world)
    try:
        frame, target = _target(pipeline, world)
        best = pipeline.plan(frame, target, object_id=0).valid()[0]
        plan = pipeline.make_plan(best)
        check = pipeline.plan_motion(plan, target)
        assert check.ok and check.motion is not None, check.reason
        assert set(check.timings_ms) >= {"plan", "time", "check", "total"}
        outcome = pipeline.execute(plan, target, check=check)
        assert outcome.success, outcome.reason
    finally:
        pipeline.close()


def test_a_motion_into_the_tray_wall_is_refused_before_the_arm_moves(world: SimWorld) -> None:
    pipeline = PickPipeline(world)
    try:
        frame, target = _target(pipeline, world)
        best = pipeline.plan(frame, target, object_id=0).valid()[0]
        plan = pipeline.make_plan(best)
        wall = next(f for f in world.fixtures() if f.name == "tray/wall-x")
        on_the_wall = replace(plan, place_position=np.array([wall.center[0], wall.center[1], wall.hi[2] - 0.01]))
        before = world.joint_positions()
        motion = _blind_to_the_tray(world, on_the_wall, before[:7])
        check = pipeline.check_motion(motion, target, gripper_width_m=plan.open_width)
        assert not check.ok and check.kind == "refused_by_check"
        assert "tray wall" in check.reason and check.phase in ("carry", "place"), check.reason
        outcome = pipeline.execute(on_the_wall, target, check=check)
        assert not outcome.success and outcome.failure == "refused_by_check"
        assert outcome.reason.startswith("refused before moving") and outcome.sim_seconds == 0.0
        assert np.array_equal(before, world.joint_positions())
        # planned with the whole cell, the same release has no motion at all, and says where
        unplanned = pipeline.plan_motion(on_the_wall, target)
        assert not unplanned.ok and unplanned.kind == "no_motion" and "tray" in unplanned.reason, unplanned.reason
    finally:
        pipeline.close()
