"""The sim's controller face (``core.arm.Arm``): joint trajectories run as a trajectory controller runs
them, goals that do not start at the arm rejected, guarded moves that stop on contact, the stop
request, and the gripper's command with its result."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from core.arm import Arm
from core.cell import WorkCell
from core.geometry import pose_matrix
from manipulation.motion import RobotModel, time_path
from sim import SceneSpec, SimWorld
from sim.oracle import oracle_top_down_grasp

DOWN = np.diag([1.0, -1.0, -1.0])


@pytest.fixture()
def world():
    w = SimWorld(SceneSpec(seed=3, entries=("red_cube_small",)), use_egl=False)
    yield w
    w.close()


def _to(world: SimWorld, robot: RobotModel, pose: np.ndarray, speed_scale: float = 0.5):
    start = world.joint_positions()[:7]
    goal = robot.solve_ik_any(pose, [start]).positions
    return time_path(robot.arm.joint_names, np.vstack([start, goal]), robot.max_velocity, robot.max_acceleration,
                     speed_scale=speed_scale), goal


def test_the_sim_is_an_arm_and_a_work_cell(world: SimWorld) -> None:
    assert isinstance(world, Arm) and isinstance(world, WorkCell)
    assert world.describe_arm().joint_names == tuple(world.joint_names()[:7])


def test_a_trajectory_is_followed_to_its_end(world: SimWorld) -> None:
    robot = RobotModel(world.describe_arm())
    trajectory, goal = _to(world, robot, pose_matrix([0.45, 0.15, 0.25], DOWN))
    result = world.follow_trajectory(trajectory)
    assert result.status == "succeeded", result
    assert np.max(np.abs(world.joint_positions()[:7] - goal)) < 5e-3
    assert result.time_s >= trajectory.duration_s


def test_a_trajectory_that_does_not_start_at_the_arm_is_rejected(world: SimWorld) -> None:
    robot = RobotModel(world.describe_arm())
    trajectory, _ = _to(world, robot, pose_matrix([0.45, 0.15, 0.25], DOWN))
    world.follow_trajectory(trajectory)
    before = world.joint_positions()
    again = world.follow_trajectory(trajectory)  # starts at home, the arm is elsewhere now
    assert again.status == "rejected" and "starts" in again.reason
    assert np.allclose(before, world.joint_positions())


def test_a_guarded_move_stops_on_contact(world: SimWorld) -> None:
    robot = RobotModel(world.describe_arm())
    above, _ = _to(world, robot, pose_matrix([0.45, -0.15, 0.15], DOWN))
    assert world.follow_trajectory(above).status == "succeeded"
    into_table, _ = _to(world, robot, pose_matrix([0.45, -0.15, -0.05], DOWN), speed_scale=0.2)
    result = world.follow_trajectory(into_table, guarded=True)
    assert result.status == "contact" and "touched" in result.reason, result
    assert world.ee_pose()[2, 3] > -0.02  # held where it touched, not driven through the table


def test_the_stop_request_halts_a_trajectory(world: SimWorld) -> None:
    robot = RobotModel(world.describe_arm())
    trajectory, goal = _to(world, robot, pose_matrix([0.45, 0.15, 0.25], DOWN), speed_scale=0.2)
    stop = threading.Event()
    stop.set()
    result = world.follow_trajectory(trajectory, stop=stop)
    assert result.status == "stopped" and result.time_s < trajectory.duration_s
    assert np.max(np.abs(world.joint_positions()[:7] - goal)) > 0.05


def test_the_gripper_reports_reaching_or_stalling(world: SimWorld) -> None:
    opened = world.command_gripper(0.08, 40.0)
    assert opened.reached_goal and not opened.stalled and opened.position_m == pytest.approx(0.08, abs=1e-3)
    closed = world.command_gripper(0.0, 40.0)
    assert closed.reached_goal and closed.position_m < 2e-3
    # around the cube the fingers stall at its width
    world.command_gripper(0.08, 40.0)
    robot = RobotModel(world.describe_arm())
    grasp = oracle_top_down_grasp(world, 0)
    above = grasp.pose.copy()
    above[2, 3] += 0.10
    trajectory, _ = _to(world, robot, above)
    assert world.follow_trajectory(trajectory).status == "succeeded"
    down, _ = _to(world, robot, grasp.pose, speed_scale=0.2)
    assert world.follow_trajectory(down).status == "succeeded"
    squeeze = world.command_gripper(0.0, 40.0)
    assert squeeze.stalled and not squeeze.reached_goal
    assert squeeze.position_m == pytest.approx(grasp.width, abs=0.01)
