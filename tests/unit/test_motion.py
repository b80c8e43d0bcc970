"""The motion stack on the sim's Panda URDF: kinematics against pybullet's, collision checks, free
motions around an obstacle, straight lines, timing within the limits sample by sample, a whole pick."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from core.cell import Fixture
from core.geometry import pose_matrix
from core.grasp import GraspCandidate, PickPlan
from core.trajectory import JointTrajectory
from manipulation.motion import (
    CollisionScene,
    MotionConfig,
    MotionPlanner,
    MotionPlanningError,
    PickMotionError,
    PickMotionPlanner,
    RobotModel,
    time_path,
)
from sim.robot import EE_LINK, PandaArm, panda_description
from sim.scene import panda_urdf_path

DOWN = np.diag([1.0, -1.0, -1.0])
TABLE = Fixture("table", "table", (-0.2, -0.8, -0.05), (1.1, 0.8, 0.0))
PLACE = np.array([0.35, -0.45, 0.12])


@pytest.fixture(scope="module")
def robot() -> RobotModel:
    return RobotModel(panda_description())


def cube_points(center: tuple[float, float, float], size: float = 0.05, step: float = 0.005) -> np.ndarray:
    axis = np.arange(-size / 2, size / 2 + 1e-9, step)
    grid = np.stack(np.meshgrid(axis, axis, axis), axis=-1).reshape(-1, 3)
    return grid + np.asarray(center)


def test_forward_kinematics_matches_pybullet(robot: RobotModel) -> None:
    client = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(panda_urdf_path()), [0, 0, 0], useFixedBase=True, physicsClientId=client)
        arm = PandaArm(client, body)
        rng = np.random.default_rng(1)
        for _ in range(5):
            q = rng.uniform(robot.lower, robot.upper)
            arm._reset_arm(q)
            state = p.getLinkState(body, EE_LINK, computeForwardKinematics=True, physicsClientId=client)
            assert np.allclose(robot.gripper_pose(q)[:3, 3], state[4], atol=1e-6)
    finally:
        p.disconnect(client)


def test_ik_reaches_poses_and_says_why_it_cannot(robot: RobotModel) -> None:
    rng = np.random.default_rng(2)
    for _ in range(10):
        q = np.clip(robot.home + rng.normal(0.0, 0.3, 7), robot.lower, robot.upper)
        target = robot.gripper_pose(q)
        solution = robot.solve_ik_any(target, [robot.home])
        assert solution.ok
        assert np.allclose(robot.gripper_pose(solution.positions)[:3, 3], target[:3, 3], atol=1e-3)
    far = robot.solve_ik_any(pose_matrix([1.6, 0.0, 0.1], DOWN), [robot.home])
    assert not far.ok and "out of reach" in far.reason


def test_trajectories_keep_every_limit_sample_by_sample(robot: RobotModel) -> None:
    rng = np.random.default_rng(3)
    names = robot.arm.joint_names
    for scale in (1.0, 0.5, 0.25):
        waypoints = np.clip(robot.home + rng.uniform(-1.2, 1.2, (6, 7)), robot.lower, robot.upper)
        traj = time_path(names, waypoints, robot.max_velocity, robot.max_acceleration, speed_scale=scale)
        assert np.all(traj.positions >= robot.urdf_lower - 1e-9) and np.all(traj.positions <= robot.urdf_upper + 1e-9)
        assert np.all(np.abs(traj.velocities) <= robot.max_velocity * scale + 1e-9)
        assert np.all(np.abs(traj.accelerations) <= robot.max_acceleration * scale**2 + 1e-9)
        # the reported velocities are the positions' own: finite differences agree with them
        dt = np.diff(traj.times_s)[:, None]
        mid = (traj.velocities[1:] + traj.velocities[:-1]) / 2.0
        assert np.allclose(np.diff(traj.positions, axis=0) / dt, mid, atol=0.02 * float(robot.max_velocity.max()))
        assert np.allclose(traj.positions[0], waypoints[0]) and np.allclose(traj.positions[-1], waypoints[-1])
        assert not np.any(traj.velocities[[0, -1]])


def test_a_blocked_free_motion_is_replanned_around_the_obstacle(robot: RobotModel) -> None:
    start = robot.solve_ik_any(pose_matrix([0.45, -0.30, 0.15], DOWN), [robot.home]).positions
    goal = robot.solve_ik_any(pose_matrix([0.45, 0.30, 0.15], DOWN), [robot.home]).positions
    wall = Fixture("wall", "tray", (0.30, -0.02, 0.0), (0.60, 0.02, 0.30))
    planner = MotionPlanner(robot, CollisionScene(robot, (TABLE, wall), table_height=0.0))
    direct = np.vstack([start, goal])
    blocked = planner.path_collision(direct)
    assert blocked is not None and blocked[1].obstacle == "fixture:wall"
    path = planner.free(start, goal, what="the test move")
    assert len(path) > 2 and planner.path_collision(path) is None
    assert np.allclose(path[0], start) and np.allclose(path[-1], goal)


def test_a_free_motion_into_an_obstacle_is_refused_with_a_reason(robot: RobotModel) -> None:
    start = robot.home
    goal = robot.solve_ik_any(pose_matrix([0.45, 0.0, 0.10], DOWN), [robot.home]).positions
    block = Fixture("tray/wall+x", "tray", (0.40, -0.10, 0.0), (0.50, 0.10, 0.25))
    planner = MotionPlanner(robot, CollisionScene(robot, (TABLE, block), table_height=0.0))
    with pytest.raises(MotionPlanningError, match="tray wall"):
        planner.free(start, goal, what="the move to the pre-grasp pose")


def test_the_target_may_be_reached_but_not_its_neighbours(robot: RobotModel) -> None:
    cube = cube_points((0.5, 0.0, 0.025), size=0.10)  # wider than the open fingers
    at_grasp = robot.solve_ik_any(pose_matrix([0.5, 0.0, 0.025], DOWN), [robot.home]).positions
    as_target = CollisionScene(robot, (TABLE,), cube, cube, table_height=0.0)
    as_neighbour = CollisionScene(robot, (TABLE,), cube, None, table_height=0.0)
    assert as_target.first_collision(at_grasp, "near", 0.08) is None
    hit = as_neighbour.first_collision(at_grasp, "near", 0.08)
    assert hit is not None and hit.obstacle == "observed" and "object in the scene" in hit.describe()


def _grasp(z: float = 0.025) -> GraspCandidate:
    return GraspCandidate(pose=pose_matrix([0.5, 0.05, z], DOWN), width=0.05, approach="top", score=0.9)


def test_a_whole_pick_is_planned_joined_and_timed(robot: RobotModel) -> None:
    scene = CollisionScene(robot, (TABLE,), cube_points((0.5, 0.05, 0.025)), cube_points((0.5, 0.05, 0.025)), table_height=0.0)
    plan = PickPlan(grasp=_grasp(), place_position=PLACE)
    motion = PickMotionPlanner(robot, scene).plan(plan, robot.home)
    phases = [s.phase for s in motion.segments]
    assert phases == ["approach", "approach", "lift", "carry", "place", "retreat", "retreat"]
    assert motion.segments[motion.close_after].guarded and motion.close_after < motion.open_after
    assert np.allclose(motion.segments[0].trajectory.start, robot.home)
    for a, b in zip(motion.segments[:-1], motion.segments[1:], strict=True):
        assert np.allclose(a.trajectory.end, b.trajectory.start, atol=1e-9)
    reached = robot.gripper_pose(motion.segments[motion.close_after].trajectory.end)
    assert np.allclose(reached[:3, 3], plan.grasp.pose[:3, 3], atol=2e-3)
    for segment in motion.segments:
        traj: JointTrajectory = segment.trajectory
        assert np.all(np.abs(traj.velocities) <= robot.max_velocity * motion.speed_scale + 1e-9)
    assert motion.duration_s > 1.0 and set(motion.timings_ms) >= {"plan", "time"}


def test_a_grasp_into_the_table_has_no_motion(robot: RobotModel) -> None:
    scene = CollisionScene(robot, (TABLE,), table_height=0.0)
    plan = PickPlan(grasp=_grasp(z=-0.02), place_position=PLACE)
    with pytest.raises(PickMotionError) as refused:
        PickMotionPlanner(robot, scene).plan(plan, robot.home)
    assert refused.value.phase == "approach" and "table" in refused.value.reason


def test_the_speed_scale_times_the_same_pick_slower(robot: RobotModel) -> None:
    scene = CollisionScene(robot, (TABLE,), table_height=0.0)
    plan = PickPlan(grasp=_grasp(), place_position=PLACE)
    fast = PickMotionPlanner(robot, scene, MotionConfig(speed_scale=1.0)).plan(plan, robot.home)
    slow = PickMotionPlanner(robot, scene, MotionConfig(speed_scale=0.25)).plan(plan, robot.home)
    assert slow.speed_scale == 0.25 and slow.duration_s > fast.duration_s
    for segment in slow.segments:
        assert np.all(np.abs(segment.trajectory.velocities) <= robot.max_velocity * 0.25 + 1e-9)
    with pytest.raises(ValueError, match="speed scale"):
        MotionConfig(speed_scale=0.0)
