"""Scripted picks judged by physics: successes into the tray, air grasps, IK failures, stop."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from core.cell import PickOutcome
from core.grasp import PICK_PHASES, GraspCandidate, PickPlan
from manipulation.motion import PickMotionError
from sim import ExecutionStep, SceneSpec, SimWorld
from sim.oracle import oracle_plan, oracle_top_down_grasp
from tests.support.cells import fixtures_only_motion


def _world(*names: str) -> SimWorld:
    return SimWorld(SceneSpec(seed=3, entries=names), use_egl=False)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["red_cube_small", "yellow_duck_small", "brown_jenga_block_medium", "blue_cylinder_small"])
def test_top_down_pick_into_tray(name: str) -> None:
    w = _world(name, "green_box_small", "white_domino_small")
    try:
        steps: list[ExecutionStep] = []
        phases: list[str] = []
        # The oracle grasps a 1.5 cm jenga block at mid-height: the fingertips, which reach ~1 cm past
        # the grasp frame (PandaGripper.tip_offset), would press on the table, where the executor's
        # guarded approach stops short of the grasp. Raise it so the tips clear the table by ~4 mm.
        offset = 0.0065 if "jenga" in name else 0.0
        plan = oracle_plan(w, 0, height_offset_m=offset)
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan), on_step=steps.append, on_phase=phases.append)
        assert out.success, out
        assert out.grasped and out.held_after_carry and out.in_tray and out.failed_phase is None
        assert out.failure is None
        assert out.phases_completed == list(PICK_PHASES) and phases == list(PICK_PHASES)
        assert w.tray.contains_xy(out.object_final_position)
        # on_step about every 0.05 s of sim time
        assert len(steps) == pytest.approx(out.sim_seconds / 0.05, rel=0.1)
        assert steps[0].joint_names == w.joint_names() and steps[0].joint_positions.shape == (9,)
        # the other objects were not disturbed much
        assert np.linalg.norm(w.object_pose(1)[:2, 3] - w.objects[1].pose[:2, 3]) < 0.02
        # a second pick goes to another free slot
        plan2 = oracle_plan(w, 1)
        out2 = w.execute_on_object(plan2, 1, fixtures_only_motion(w, plan2))
        assert out2.success, out2
        assert np.linalg.norm(out2.object_final_position[:2] - out.object_final_position[:2]) > 0.03
    finally:
        w.close()


@pytest.mark.slow
def test_grasping_air_fails_at_grasp_or_lift() -> None:
    w = _world("red_cube_small")
    try:
        plan = oracle_plan(w, 0, height_offset_m=0.10)
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan))
        assert not out.success and not out.grasped and not out.in_tray
        assert out.failed_phase in ("grasp", "lift"), out
        assert out.failure in ("nothing_grasped", "slipped_on_lift")
        assert w.objects[0].position[2] < 0.05  # still on the table
    finally:
        w.close()


def test_unreachable_place_has_no_motion_and_nothing_moves() -> None:
    w = _world("red_cube_small")
    try:
        before = w.joint_positions()
        plan = PickPlan(grasp=oracle_top_down_grasp(w, 0), place_position=np.array([1.8, 0.0, 0.2]))
        with pytest.raises(PickMotionError) as refused:
            fixtures_only_motion(w, plan)
        assert refused.value.phase == "carry" and "out of reach" in refused.value.reason, refused.value.reason
        assert np.array_equal(before, w.joint_positions())
    finally:
        w.close()


def test_stop_event_stops_the_pick() -> None:
    w = _world("red_cube_small")
    try:
        stop = threading.Event()
        seen: list[ExecutionStep] = []

        def on_step(s: ExecutionStep) -> None:
            seen.append(s)
            if s.sim_time_s > 0.5:
                stop.set()

        plan = oracle_plan(w, 0)
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan), on_step=on_step, stop=stop)
        assert not out.success and out.failed_phase == "approach" and out.reason == "stopped by operator"
        assert out.failure == "stopped"
    finally:
        w.close()


@pytest.mark.slow
def test_pick_from_worker_thread() -> None:
    w = _world("orange_cube_medium")
    try:
        result: list[PickOutcome] = []
        plan = oracle_plan(w, 0)
        motion = fixtures_only_motion(w, plan)
        t = threading.Thread(target=lambda: result.append(w.execute_on_object(plan, 0, motion)))
        t.start()
        t.join(60)
        assert result and result[0].success
    finally:
        w.close()


def _grasp_over_the_box(w: SimWorld) -> GraspCandidate:
    # the oracle grasp on the cube, moved sideways over the box beside it and below its top
    grasp = oracle_top_down_grasp(w, 0)
    grasp.pose[:2, 3] = w.object_center(1)[:2]
    grasp.pose[2, 3] = 0.02
    return grasp


@pytest.mark.slow
def test_free_motion_into_a_neighbour_fails_as_collision_on_approach() -> None:
    # a pre-grasp pose 1 cm back from the grasp lies inside the box: the free motion there hits it
    w = _world("red_cube_small", "blue_box_medium")
    try:
        plan = PickPlan(grasp=_grasp_over_the_box(w), place_position=w.place_position(), pre_grasp_distance=0.01)
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan))
        assert not out.success and out.failed_phase == "approach", out
        assert out.failure == "collision_on_approach" and "collision on approach" in out.reason
    finally:
        w.close()


@pytest.mark.slow
def test_guarded_approach_stops_on_a_neighbour_and_closes_there() -> None:
    # from a pre-grasp 10 cm above, the straight line in meets the box's top: the move stops there
    # and closes; the fingers hold the box, not the cube, so the pick fails at the grasp and says why
    w = _world("red_cube_small", "blue_box_medium")
    try:
        box_before = w.object_center(1)
        plan = PickPlan(grasp=_grasp_over_the_box(w), place_position=w.place_position())
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan))
        assert not out.success and out.failed_phase == "grasp" and out.failure == "nothing_grasped", out
        assert "not the target" in out.reason and "short on contact" in out.reason, out.reason
        assert float(np.linalg.norm(w.object_center(1)[:2] - box_before[:2])) < 0.05  # let go, not thrown
    finally:
        w.close()


@pytest.mark.slow
def test_guarded_approach_that_touches_the_table_still_picks() -> None:
    # the grasp frame on the table top: the fingertips (about 1 cm past it) meet the table first, the move stops and the
    # fingers close on the cube's lower half, which physics then lifts into the tray
    w = _world("red_cube_small")
    try:
        grasp = oracle_top_down_grasp(w, 0)
        grasp.pose[2, 3] = 0.0
        plan = PickPlan(grasp=grasp, place_position=w.place_position())
        with pytest.raises(PickMotionError, match="table"):
            fixtures_only_motion(w, plan)  # the check before motion refuses a grasp into the table...
        # ...and the sim's guarded approach, given such a motion anyway, stops on the contact it senses
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan, without=("table",)))
        assert out.success, out
        assert "short on contact" in out.reason and "placed in the tray" in out.reason, out.reason
    finally:
        w.close()


@pytest.mark.slow
@pytest.mark.parametrize("any_object", [False, True])
def test_fingers_closing_on_another_object(any_object: bool) -> None:
    # the oracle grasp of the box, executed for the cube: an operator's pick fails at the grasp (not
    # the object asked for); clutter removal's rule (any_object) takes the box instead
    w = _world("red_cube_small", "blue_box_medium")
    try:
        plan = PickPlan(grasp=oracle_top_down_grasp(w, 1), place_position=w.place_position())
        out = w.execute_on_object(plan, 0, fixtures_only_motion(w, plan), any_object=any_object)
        if any_object:
            assert out.success and out.picked_object == 1 and "took it instead" in out.reason, out
            assert "blue_box" in out.target_label and w.tray.contains_xy(w.object_center(1))
        else:
            assert not out.success and out.failed_phase == "grasp" and out.failure == "nothing_grasped", out
            assert out.picked_object == 0 and "not the target" in out.reason
            assert not w.tray.contains_xy(w.object_center(1))
    finally:
        w.close()
