"""The twin (``pipeline.twin``): a planned pick played in a pybullet copy of the sim's Panda.

The motions are joint-space lines between IK answers for top-down gripper poses over the sim's table
and tray; the scenes are crafted point clouds. Every refusal must name the first problem in time
order in operator words, and the twin must never touch another pybullet client.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import pybullet as p
import pytest

import sim.scene as sim_scene
from core.arm import ArmDescription
from core.cell import Fixture
from core.geometry import pose_from_xyzw
from core.grasp import PickPhase
from core.trajectory import JointTrajectory, MotionSegment, PickMotion
from pipeline.twin import TwinCheck, TwinScene
from sim.robot import EE_LINK, HOME_CONFIGURATION, PandaArm
from tests.support.clouds import box_surface, table_points
from tests.support.poses import top_down

FloatArray = npt.NDArray[np.float64]

JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
HOME = np.array(HOME_CONFIGURATION)
TARGET_XY = (0.5, 0.0)
TRAY_XY = sim_scene.TRAY_CENTER_XY


def panda_arm() -> ArmDescription:
    return ArmDescription(
        urdf=sim_scene.panda_urdf_path(),
        joint_names=JOINTS,
        gripper_frame="panda_grasptarget",
        base_pose=np.eye(4),
        max_acceleration=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
        home=HOME_CONFIGURATION,
        gripper_max_opening_m=0.08,
    )


def fixtures() -> tuple[Fixture, ...]:
    """The sim's table (top at z = 0) and its tray as a floor and four 1 cm walls."""
    x, y = TRAY_XY
    o, w, top, floor = sim_scene.TRAY_OUTER_HALF, 0.01, sim_scene.TRAY_TOP_Z, sim_scene.TRAY_FLOOR_Z
    return (
        Fixture("table", "table", (-0.2, -0.8, -0.05), (1.1, 0.8, 0.0)),
        Fixture("tray/floor", "tray", (x - o, y - o, 0.0), (x + o, y + o, floor)),
        Fixture("tray/wall+x", "tray", (x + o - w, y - o, 0.0), (x + o, y + o, top)),
        Fixture("tray/wall-x", "tray", (x - o, y - o, 0.0), (x - o + w, y + o, top)),
        Fixture("tray/wall+y", "tray", (x - o, y + o - w, 0.0), (x + o, y + o, top)),
        Fixture("tray/wall-y", "tray", (x - o, y - o, 0.0), (x + o, y - o + w, top)),
    )


def target_points() -> FloatArray:
    """A 4 x 4 x 6 cm box standing on the table at TARGET_XY, as the camera's points of it."""
    return box_surface((*TARGET_XY, 0.03), (0.04, 0.04, 0.06), spacing=0.004)


def scene(obstacles: FloatArray | None = None, target: FloatArray | None = None) -> TwinScene:
    """The table's own points (the twin must not take them for an object), plus ``obstacles``."""
    table = table_points(half=0.3, spacing=0.01, center=(0.45, 0.1))
    points = table if obstacles is None else np.vstack([table, obstacles])
    return TwinScene(fixtures(), points, target_points() if target is None else target)


def line(q0: FloatArray, q1: FloatArray, duration_s: float, samples: int = 6) -> JointTrajectory:
    """A straight line in joint space at constant speed."""
    times = np.linspace(0.0, duration_s, samples)
    positions = q0[None, :] + (times / duration_s)[:, None] * (q1 - q0)[None, :]
    velocities = np.broadcast_to((q1 - q0) / duration_s, positions.shape).copy()
    return JointTrajectory(JOINTS, times, positions, velocities, np.zeros_like(positions))


class Kinematics:
    """IK and FK for the sim's Panda in a scratch client of the test's own."""

    def __init__(self) -> None:
        self.client = p.connect(p.DIRECT)
        self.body = p.loadURDF(str(sim_scene.panda_urdf_path()), useFixedBase=True, physicsClientId=self.client)
        self.arm = PandaArm(self.client, self.body)

    def ik(self, xyz: tuple[float, float, float], seed: FloatArray) -> FloatArray:
        result = self.arm.solve_ik(top_down(*xyz), seed=seed)
        assert result.ok, result.reason
        return result.joint_positions

    def fk(self, q: FloatArray) -> FloatArray:
        for j, v in enumerate(q):
            p.resetJointState(self.body, j, float(v), physicsClientId=self.client)
        state = p.getLinkState(self.body, EE_LINK, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_from_xyzw(state[4], state[5])

    def close(self) -> None:
        p.disconnect(physicsClientId=self.client)


class Waypoints:
    """Joints of the pick's poses: home, above the target, at the grasp, above the tray, in it."""

    def __init__(self, kin: Kinematics) -> None:
        self.home = HOME
        self.pre = kin.ik((*TARGET_XY, 0.20), HOME)
        self.grasp = kin.ik((*TARGET_XY, 0.035), self.pre)
        self.lift = kin.ik((*TARGET_XY, 0.20), self.grasp)
        self.above_tray = kin.ik((*TRAY_XY, 0.25), self.lift)
        self.place = kin.ik((*TRAY_XY, 0.12), self.above_tray)
        self.grasp_pose = kin.fk(self.grasp)


def pick(w: Waypoints, **replace: FloatArray) -> PickMotion:
    """The whole pick as seven joint-space lines (two approach, lift, carry, place, two retreat);
    ``replace`` swaps waypoints ("grasp", "above_tray", ...) for others."""
    names = ("home", "pre", "grasp", "lift", "above_tray", "place")
    q: dict[str, FloatArray] = {name: replace[name] if name in replace else getattr(w, name) for name in names}
    legs: list[tuple[PickPhase, str, str, float]] = [
        ("approach", "home", "pre", 1.5),
        ("approach", "pre", "grasp", 1.0),
        ("lift", "grasp", "lift", 0.8),
        ("carry", "lift", "above_tray", 1.6),
        ("place", "above_tray", "place", 0.8),
        ("retreat", "place", "above_tray", 0.6),
        ("retreat", "above_tray", "home", 1.4),
    ]
    segments = tuple(
        MotionSegment(phase, "line", line(q[a], q[b], duration), guarded=(i == 1))
        for i, (phase, a, b, duration) in enumerate(legs)
    )
    return PickMotion(segments, close_after=1, open_after=4, grasp_pose=w.grasp_pose, place_pose=np.eye(4))


@pytest.fixture(scope="module")
def kin() -> Iterator[Kinematics]:
    k = Kinematics()
    yield k
    k.close()


@pytest.fixture(scope="module")
def waypoints(kin: Kinematics) -> Waypoints:
    return Waypoints(kin)


@pytest.fixture(scope="module")
def twin() -> Iterator[TwinCheck]:
    with TwinCheck(panda_arm()) as t:
        yield t


def test_a_clear_pick_over_an_empty_table_is_accepted(twin: TwinCheck, waypoints: Waypoints) -> None:
    verdict = twin.check(pick(waypoints), scene(), HOME)
    assert verdict.ok, verdict.reason
    assert verdict.kind == "clear"
    assert verdict.segment is None and verdict.phase is None and verdict.time_s is None
    assert verdict.check_ms > 0.0


def test_an_object_in_the_carry_path_refuses_the_pick(twin: TwinCheck, kin: Kinematics, waypoints: Waypoints) -> None:
    motion = pick(waypoints)
    carry = motion.segments[3].trajectory
    middle = kin.fk(carry.sample(carry.duration_s / 2)[0])[:3, 3]
    top = middle[2] + 0.06  # above the finger tips, up to the hand
    tall_box = box_surface((middle[0], middle[1], top / 2), (0.08, 0.08, top), spacing=0.005)
    verdict = twin.check(motion, scene(tall_box), HOME)
    assert not verdict.ok
    assert verdict.kind == "collision"
    assert verdict.segment == 3 and verdict.phase == "carry"
    assert "an object in the scene" in verdict.reason and "into the carry" in verdict.reason
    assert verdict.time_s is not None and 0.0 < verdict.time_s < carry.duration_s / 2
    # The obstacle bodies are replaced per check: without the box the same motion is clear again.
    assert twin.check(motion, scene(), HOME).ok


def test_a_hand_driven_into_the_table_is_refused_naming_the_table(
    twin: TwinCheck, kin: Kinematics, waypoints: Waypoints
) -> None:
    below = kin.ik((0.6, -0.2, -0.03), waypoints.pre)
    verdict = twin.check(pick(waypoints, grasp=below, lift=below), scene(), HOME)
    assert verdict.kind == "collision", verdict.reason
    assert verdict.segment == 1 and verdict.phase == "approach"
    assert "would hit the table" in verdict.reason and "into the approach" in verdict.reason


def test_a_place_on_the_tray_wall_is_refused_naming_the_tray(
    twin: TwinCheck, kin: Kinematics, waypoints: Waypoints
) -> None:
    wall_x = TRAY_XY[0] + sim_scene.TRAY_OUTER_HALF - 0.005
    on_wall = kin.ik((wall_x, TRAY_XY[1], 0.04), waypoints.above_tray)
    verdict = twin.check(pick(waypoints, place=on_wall), scene(), HOME)
    assert verdict.kind == "collision", verdict.reason
    assert verdict.segment == 4 and verdict.phase == "place"
    assert "would hit the tray wall" in verdict.reason and "into the place" in verdict.reason


def test_a_joint_beyond_its_limit_is_refused(twin: TwinCheck, waypoints: Waypoints) -> None:
    beyond = waypoints.pre.copy()
    beyond[0] = 3.05  # panda_joint1 stops at 2.9671 rad
    verdict = twin.check(pick(waypoints, pre=beyond), scene(), HOME)
    assert verdict.kind == "joint_limit", verdict.reason
    assert verdict.segment == 0 and verdict.phase == "approach"
    assert "panda_joint1" in verdict.reason and "outside its limits" in verdict.reason


def test_a_motion_that_does_not_start_where_the_arm_is_is_refused(twin: TwinCheck, waypoints: Waypoints) -> None:
    elsewhere = HOME.copy()
    elsewhere[2] += 0.1
    verdict = twin.check(pick(waypoints), scene(), elsewhere)
    assert verdict.kind == "bad_start" and verdict.segment == 0 and verdict.time_s == 0.0
    assert "panda_joint3" in verdict.reason
    # An arm that reports its fingers after the planning group: the extra values are not joints of the motion.
    assert twin.check(pick(waypoints), scene(), np.r_[HOME, 0.04, 0.04]).ok


def test_segments_that_do_not_join_are_refused(twin: TwinCheck, waypoints: Waypoints) -> None:
    motion = pick(waypoints)
    jumped = line(waypoints.lift + 0.05, waypoints.above_tray, 1.6)
    segments = (*motion.segments[:3], MotionSegment("carry", "free", jumped), *motion.segments[4:])
    verdict = twin.check(PickMotion(segments, 1, 4, motion.grasp_pose, motion.place_pose), scene(), HOME)
    assert verdict.kind == "bad_start" and verdict.segment == 3 and verdict.phase == "carry"
    assert "where the lift ends" in verdict.reason


def test_a_grasp_pose_the_motion_does_not_reach_is_refused(twin: TwinCheck, waypoints: Waypoints) -> None:
    motion = pick(waypoints)
    elsewhere = waypoints.grasp_pose.copy()
    elsewhere[:3, 3] += (0.0, 0.02, 0.0)
    verdict = twin.check(PickMotion(motion.segments, 1, 4, elsewhere, motion.place_pose), scene(), HOME)
    assert verdict.kind == "reach", verdict.reason
    assert verdict.segment == 1 and verdict.phase == "approach"
    assert verdict.time_s == pytest.approx(motion.segments[1].trajectory.duration_s)
    assert "2.0 cm" in verdict.reason


def test_the_target_may_be_touched_but_the_same_points_as_an_obstacle_refuse(
    twin: TwinCheck, waypoints: Waypoints
) -> None:
    motion = pick(waypoints)
    target = target_points()
    narrow = 0.03  # an opening narrower than the 4 cm target: the fingers overlap its points at the grasp
    # The target's skin left in the scene cloud (mixed depth pixels at its rim): within a voxel of it.
    skin = target + np.random.default_rng(0).normal(0.0, 0.002, target.shape)
    verdict = twin.check(motion, scene(obstacles=skin, target=target), HOME, gripper_width_m=narrow)
    assert verdict.ok, verdict.reason

    verdict = twin.check(motion, scene(obstacles=target, target=np.zeros((0, 3))), HOME, gripper_width_m=narrow)
    assert verdict.kind == "collision", verdict.reason
    assert verdict.segment == 1 and verdict.phase == "approach"
    # the approach is guarded: its fingers would meet the object well short of the grasp
    assert "short of the grasp, a finger on an object in the scene" in verdict.reason


def test_an_arm_folding_onto_itself_is_refused(twin: TwinCheck, waypoints: Waypoints) -> None:
    folded = HOME.copy()
    folded[1], folded[3], folded[5] = 1.0, -3.0, 3.7
    motion = PickMotion(
        (MotionSegment("approach", "free", line(HOME, folded, 1.0)),), 0, 0, waypoints.grasp_pose, np.eye(4)
    )
    verdict = twin.check(motion, TwinScene((), np.zeros((0, 3)), np.zeros((0, 3))), HOME)
    assert verdict.kind == "self_collision", verdict.reason
    assert verdict.segment == 0 and "would hit" in verdict.reason


def test_verdicts_survive_the_twin_emptying_its_client(
    monkeypatch: pytest.MonkeyPatch, kin: Kinematics, waypoints: Waypoints
) -> None:
    """Every few rebuilt bodies the twin resets its client and loads the arm again (pybullet keeps removed
    bodies' shapes); the checks after a reset must answer as before."""
    monkeypatch.setattr("pipeline.twin.REBUILDS_BEFORE_RESET", 3)
    motion = pick(waypoints)
    blocked = scene(obstacles=target_points(), target=np.zeros((0, 3)))
    with TwinCheck(panda_arm()) as fresh:
        for _ in range(3):
            assert fresh.check(motion, scene(), HOME, gripper_width_m=0.03).ok
            assert fresh.check(motion, blocked, HOME, gripper_width_m=0.03).kind == "collision"


def test_the_twin_never_moves_another_client(waypoints: Waypoints) -> None:
    other = p.connect(p.DIRECT)
    try:
        body = p.loadURDF(str(sim_scene.panda_urdf_path()), useFixedBase=True, physicsClientId=other)
        joints = list(range(p.getNumJoints(body, physicsClientId=other)))
        for j, v in zip(joints, [0.3, -0.2, 0.1, -1.9, 0.05, 1.2, 0.4], strict=False):
            p.resetJointState(body, j, v, physicsClientId=other)
        before = p.getJointStates(body, joints, physicsClientId=other)
        with TwinCheck(panda_arm()) as twin:
            assert twin.client != other
            assert twin.check(pick(waypoints), scene(), HOME).ok
            elsewhere = waypoints.pre.copy()
            elsewhere[0] = 3.05
            assert not twin.check(pick(waypoints, pre=elsewhere), scene(), HOME).ok
        assert p.getJointStates(body, joints, physicsClientId=other) == before
        assert p.getNumBodies(physicsClientId=other) == 1
    finally:
        p.disconnect(physicsClientId=other)


def test_malformed_input_raises(twin: TwinCheck, waypoints: Waypoints) -> None:
    motion = pick(waypoints)
    renamed = JointTrajectory(
        tuple(f"joint{i}" for i in range(1, 8)),
        motion.segments[0].trajectory.times_s,
        motion.segments[0].trajectory.positions,
        motion.segments[0].trajectory.velocities,
        motion.segments[0].trajectory.accelerations,
    )
    segments = (MotionSegment("approach", "free", renamed), *motion.segments[1:])
    with pytest.raises(ValueError, match="joint"):
        twin.check(PickMotion(segments, 1, 4, motion.grasp_pose, motion.place_pose), scene(), HOME)
    with pytest.raises(ValueError, match="start"):
        twin.check(motion, scene(), HOME[:3])


def test_the_fast_contact_query_agrees_with_closest_points(twin: TwinCheck, kin: Kinematics) -> None:
    """The twin finds contacts with one collision detection pass per sample; over random joints near
    the table, objects and tray it must find exactly what per-link ``getClosestPoints`` finds."""
    clutter = np.vstack(
        [
            box_surface(c, s, spacing=0.005)
            for c, s in [((0.5, 0.15, 0.05), 0.1), ((0.4, -0.2, 0.08), (0.06, 0.1, 0.16))]
        ]
    )
    twin.check(pick(Waypoints(kin)), scene(clutter), HOME)  # builds the scene's bodies
    c, robot = twin.client, twin._robot  # the internals, on purpose: the query itself is under test
    obstacles = [o.body for o in (twin._fixtures, *twin._voxels) if o is not None]
    rng = np.random.default_rng(4)
    lows, highs = np.array([-1.2, 0.0, -1.0, -2.8, -1.5, 0.5, -1.5]), np.array([1.2, 1.4, 1.0, -0.5, 1.5, 3.0, 1.5])
    found = 0
    for q in rng.uniform(lows, highs, (150, 7)):
        p.resetJointStatesMultiDof(robot, list(range(7)), q[:, None].tolist(), physicsClientId=c)
        fast = twin._contact() is not None
        exact = any(
            point[3] != -1  # the base stands on the table
            for body in obstacles
            for point in p.getClosestPoints(robot, body, 0.0, physicsClientId=c)
        ) or any(
            p.getClosestPoints(robot, robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=c)
            for a, b in twin._self_pairs
        )
        assert fast == exact, q
        found += exact
    assert 10 < found < 140  # both kinds of answer were tried


if __name__ == "__main__":
    import time

    k = Kinematics()
    w = Waypoints(k)
    whole = pick(w)
    busy = scene(np.vstack([box_surface((0.5, 0.16, 0.05), 0.08), box_surface((0.62, -0.15, 0.03), 0.06)]))
    t0 = time.perf_counter()
    check = TwinCheck(panda_arm())
    print(f"TwinCheck start-up: {(time.perf_counter() - t0) * 1e3:.1f} ms")
    same = [check.check(whole, busy, HOME).check_ms for _ in range(21)][1:]
    moved = [
        check.check(
            whole, scene(busy.obstacle_points[busy.obstacle_points[:, 2] > 0.005] + (0.0, 0.0, 0.001 * i)), HOME
        ).check_ms
        for i in range(20)
    ]
    print(f"whole pick, {len(whole.segments)} segments, {whole.duration_s:.1f} s of motion:")
    print(f"  median check {np.median(same):.1f} ms (same scene), {np.median(moved):.1f} ms (new scene each check)")
    check.close()
    k.close()


def test_a_guarded_approach_may_end_on_a_neighbour_just_short_of_the_grasp(
    twin: TwinCheck, waypoints: Waypoints
) -> None:
    motion = pick(waypoints)
    grasp = waypoints.grasp_pose
    # a 2 x 2 cm neighbour under one finger, 1.5 cm outside the target's side
    finger = grasp[:3, 3] + grasp[:3, 1] * 0.05

    def neighbour(height: float) -> FloatArray:
        return box_surface((finger[0], finger[1], height / 2.0), (0.02, 0.02, height), spacing=0.004)

    low = twin.check(motion, scene(obstacles=neighbour(0.03)), HOME)
    assert low.ok, low.reason  # the fingers first touch it within the guard's reach of the grasp: they close there
    unguarded = replace(motion, segments=tuple(replace(s, guarded=False) for s in motion.segments))
    touched = twin.check(unguarded, scene(obstacles=neighbour(0.03)), HOME)
    assert not touched.ok and "finger" in touched.reason, touched.reason  # the same line unguarded: a collision
    tall = twin.check(motion, scene(obstacles=neighbour(0.09)), HOME)
    assert not tall.ok and tall.phase == "approach"
    assert "short of the grasp" in tall.reason, tall.reason
