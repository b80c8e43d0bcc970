"""Picks judged by sensors only (``pipeline.sensed``): the sim's world as the camera, the layout and the
arm of a ``ComposedCell``, each outcome checked against the sim's ground truth as well; and the
camera's second look (``observe_placement``) on synthetic frames."""

from __future__ import annotations

import threading
from dataclasses import replace

import numpy as np
import pytest

from core.cell import ExecutionStep, Fixture, WorkCell
from core.frames import CameraIntrinsics, RGBDFrame
from core.grasp import PICK_PHASES, PickPhase
from core.trajectory import JointTrajectory
from pipeline import ComposedCell, GraspTarget, PickPipeline, SensedConfig
from pipeline.sensed import finger_opening, observe_placement
from sim import SceneSpec, SimWorld


@pytest.fixture()
def world():
    w = SimWorld(SceneSpec(seed=3, entries=("red_cube_small",)), use_egl=False)
    yield w
    w.close()


@pytest.fixture()
def cell(world: SimWorld):
    return ComposedCell(world, world, world)


@pytest.fixture()
def pipeline(cell: ComposedCell):
    p = PickPipeline(cell)
    yield p
    p.close()


def _target(pipeline: PickPipeline) -> GraspTarget:
    frame = pipeline.observe()
    assert frame.segmentation is not None
    return pipeline.target_from_mask(frame, frame.segmentation == 0, label="red cube")


def _in_tray(world: SimWorld, object_id: int = 0) -> bool:
    lo, hi = world.object_aabb(object_id)
    return bool(world.tray.contains_xy((lo + hi) / 2.0, margin=0.01) and lo[2] < world.tray.top_z)


def test_a_composed_cell_is_a_work_cell_that_delegates(world: SimWorld, cell: ComposedCell) -> None:
    assert isinstance(cell, WorkCell)
    assert cell.joint_names() == world.joint_names() and cell.table_height == world.table_height
    assert cell.named_regions() == world.named_regions() and cell.robot_description() == world.robot_description()
    # no frame seen yet: the release goes over the tray's centre, at the sim's drop height
    assert np.allclose(cell.place_position(), world.place_position())
    ok, why = cell.reachability_check(np.array([[1, 0, 0, 0.5], [0, -1, 0, 0.0], [0, 0, -1, 0.05], [0, 0, 0, 1.0]]))
    assert ok, why


def test_a_pick_is_a_success_by_the_sensors_and_by_physics(world: SimWorld, pipeline: PickPipeline) -> None:
    target = _target(pipeline)
    plan = pipeline.make_plan(pipeline.plan(target.pick_target.frame, target, object_id=0).valid()[0])
    check = pipeline.plan_motion(plan, target)
    assert check.ok and check.motion is not None, check.reason
    phases: list[PickPhase] = []
    steps: list[ExecutionStep] = []
    out = pipeline.execute(plan, target, check=check, on_phase=phases.append, on_step=steps.append)
    assert out.success and out.in_tray and out.failure is None, out.reason
    assert out.grasped and out.held_after_carry and out.target_label == "red cube" and out.picked_object is None
    assert phases == list(PICK_PHASES) and out.phases_completed == list(PICK_PHASES)
    assert len(steps) >= len(check.motion.segments) and {s.phase for s in steps} == set(PICK_PHASES)
    assert out.sim_seconds >= 0.9 * check.motion.duration_s
    assert _in_tray(world), f"physics disagrees: the cube rests at {world.object_center(0)}"
    assert world.tray.contains_xy(out.object_final_position)  # where the camera saw it land
    # the cell's next release skips the slot the camera now sees taken
    assert not np.allclose(pipeline.make_plan(pipeline.plan(target.pick_target.frame, target, object_id=0)
                                              .valid()[0]).place_position, plan.place_position)


def test_a_grasp_beside_the_object_is_nothing_grasped(world: SimWorld, pipeline: PickPipeline) -> None:
    target = _target(pipeline)
    best = pipeline.plan(target.pick_target.frame, target, object_id=0).valid()[0]
    pose = best.pose.copy()
    pose[1, 3] -= 0.10  # 10 cm to the side, away from the tray
    plan = pipeline.make_plan(replace(best, pose=pose))
    check = pipeline.plan_motion(plan, target)
    assert check.ok, check.reason
    before = world.object_center(0)
    out = pipeline.execute(plan, target, check=check)
    assert not out.success and out.failure == "nothing_grasped" and out.failed_phase == "grasp", out.reason
    assert not out.grasped and out.phases_completed == ["approach"]
    assert np.linalg.norm(world.object_center(0) - before) < 0.01  # physics: the cube never left its spot
    # recovery: the fingers opened again and the hand backed off upwards
    assert world.joint_positions()[7:].sum() > 0.05 and world.ee_pose()[2, 3] > pose[2, 3] + 0.05


def test_the_stop_event_stops_the_pick(world: SimWorld, pipeline: PickPipeline) -> None:
    target = _target(pipeline)
    plan = pipeline.make_plan(pipeline.plan(target.pick_target.frame, target, object_id=0).valid()[0])
    stop = threading.Event()

    def on_phase(phase: PickPhase) -> None:
        if phase == "lift":
            stop.set()

    out = pipeline.execute(plan, target, on_phase=on_phase, stop=stop)
    assert not out.success and out.failure == "stopped" and out.failed_phase == "lift", out.reason
    assert out.phases_completed == ["approach", "grasp"]
    assert not _in_tray(world)


def test_a_motion_that_does_not_start_at_the_arm_is_no_motion(world: SimWorld, cell: ComposedCell,
                                                              pipeline: PickPipeline) -> None:
    target = _target(pipeline)
    plan = pipeline.make_plan(pipeline.plan(target.pick_target.frame, target, object_id=0).valid()[0])
    check = pipeline.plan_motion(plan, target)
    assert check.motion is not None
    first = check.motion.segments[0]
    t = first.trajectory
    moved = replace(first, trajectory=JointTrajectory(t.joint_names, t.times_s, t.positions + 0.2, t.velocities,
                                                      t.accelerations))
    motion = replace(check.motion, segments=(moved, *check.motion.segments[1:]))
    joints, clock = world.joint_positions(), world.sim_time_s
    out = cell.execute(plan, target.pick_target, motion)
    assert not out.success and out.failure == "no_motion" and out.failed_phase == "approach", out.reason
    assert "does not start where the arm is" in out.reason and out.sim_seconds == 0.0
    assert np.array_equal(world.joint_positions(), joints) and world.sim_time_s == clock  # nothing moved


def test_finger_opening_is_the_sum_of_the_joints_after_the_planning_group() -> None:
    names = ["j1", "j2", "finger_left", "finger_right"]
    assert finger_opening(names, [0.3, 0.4, 0.01, 0.015], ("j1", "j2")) == pytest.approx(0.025)
    assert finger_opening(names[:2], [0.3, 0.4], ("j1", "j2")) is None


# ----------------------------------------------------------------------------------------- synthetic frames
class _Layout:
    """A table at z = 0 and a tray (floor 1 cm thick) at x 0.1..0.4, y -0.2..0.2."""

    table_height = 0.0

    def fixtures(self) -> tuple[Fixture, ...]:
        return (Fixture("table", "table", (-1.0, -1.0, -0.05), (1.0, 1.0, 0.0)),
                Fixture("tray/floor", "tray", (0.1, -0.2, 0.0), (0.4, 0.2, 0.01)))

    def fixture_boxes(self):
        return (((0.1, -0.2, -0.01), (0.4, 0.2, 0.014)),)

    def named_regions(self):
        return {"tray": ((0.1, -0.2, 0.0), (0.4, 0.2, 0.06))}


INTRINSICS = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
DOWN = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 1.0], [0.0, 0.0, 0.0, 1.0]])
"""A camera 1 m above the table looking straight down (OpenCV axes: x right, y down, z forward)."""
SPOT = (slice(20, 29), slice(10, 19))  # the object's pixels at x -0.44..-0.28 on the table
IN_TRAY = (slice(20, 29), slice(42, 49))  # pixels over the tray floor (x 0.19..0.30 at the top)
TRAY = (slice(14, 35), slice(37, 53))


def _frame(object_at: tuple[slice, slice] | None, scale: float = 1.0) -> RGBDFrame:
    depth = np.ones((48, 64), dtype=np.float32)
    depth[TRAY] = 0.99  # the tray floor, 1 cm up
    if object_at is not None:
        depth[object_at] = 0.95  # a 5 cm object
    return RGBDFrame(np.zeros((48, 64, 3), np.uint8), depth * np.float32(scale), INTRINSICS, DOWN)


def _mask() -> np.ndarray:
    mask = np.zeros((48, 64), dtype=bool)
    mask[SPOT] = True
    return mask


def test_the_second_look_sees_the_object_leave_its_spot_and_land_in_the_tray() -> None:
    seen = observe_placement(_frame(SPOT), _frame(IN_TRAY), _mask(), _Layout())
    assert seen.gone and seen.arrived and seen.gone_fraction == 1.0 and seen.new_tray_points == 63
    assert 0.18 <= seen.new_centroid[0] <= 0.31 and seen.new_centroid[2] == pytest.approx(0.05, abs=1e-3)
    # a global depth-scale drift of the second frame changes nothing
    drifted = observe_placement(_frame(SPOT), _frame(IN_TRAY, scale=1.02), _mask(), _Layout())
    assert drifted.gone and drifted.arrived and drifted.depth_ratio == pytest.approx(1.02)


def test_the_second_look_of_an_unchanged_scene_sees_nothing_placed() -> None:
    same = observe_placement(_frame(SPOT), _frame(SPOT), _mask(), _Layout())
    assert not same.gone and not same.arrived and same.new_tray_points == 0
    dropped = observe_placement(_frame(SPOT), _frame(None), _mask(), _Layout())  # gone, but not into the tray
    assert dropped.gone and not dropped.arrived
    thin = SensedConfig(min_new_tray_points=100)  # fewer changed pixels than the minimum are not an object
    assert not observe_placement(_frame(SPOT), _frame(IN_TRAY), _mask(), _Layout(), thin).arrived
