"""Panda arm: IK verified by FK, reachability without side effects, gripper frame convention."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pytest

from sim import SceneSpec, SimWorld
from sim.oracle import top_down_rotation


@pytest.fixture(scope="module")
def world() -> Iterator[SimWorld]:
    w = SimWorld(SceneSpec(seed=0, num_objects=3), use_egl=False)
    yield w
    w.close()


def _pose(xyz: tuple[float, float, float]) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = top_down_rotation((0.0, 1.0))
    t[:3, 3] = xyz
    return t


def test_joint_names_and_home(world: SimWorld) -> None:
    names = world.joint_names()
    assert names[:7] == [f"panda_joint{i}" for i in range(1, 8)]
    assert names[7:] == ["panda_finger_joint1", "panda_finger_joint2"]
    assert world.joint_positions().shape == (9,)


def test_ik_reaches_pose_over_table(world: SimWorld) -> None:
    target = _pose((0.5, 0.0, 0.15))
    res = world.solve_ik(target)
    assert res.ok and res.within_limits
    assert res.position_error_m < 0.002 and res.orientation_error_rad < 0.01
    ok, why = world.reachability_check(target)
    assert ok, why


def test_ik_first_ok_stops_at_an_answer_within_tolerance(world: SimWorld) -> None:
    target = _pose((0.45, -0.1, 0.12))
    quick, refined = world.solve_ik(target, first_ok=True), world.solve_ik(target)
    assert quick.ok and refined.ok
    assert refined.position_error_m <= quick.position_error_m + 1e-9
    # the reachability check asks first_ok questions: its answers are the refined solver's
    assert world.reachability_check(target)[0]
    assert not world.solve_ik(_pose((2.0, 0.0, 0.3)), first_ok=True).ok


def test_ik_refuses_far_pose(world: SimWorld) -> None:
    ok, why = world.reachability_check(_pose((2.0, 0.0, 0.3)))
    assert not ok and why
    assert not world.solve_ik(_pose((2.0, 0.0, 0.3))).ok


def test_reachability_check_does_not_move_the_robot(world: SimWorld) -> None:
    before = world.joint_positions()
    ee_before = world.ee_pose()
    world.reachability_check(_pose((0.45, 0.2, 0.1)))
    world.reachability_check(_pose((2.0, 0.0, 0.3)))
    assert np.array_equal(before, world.joint_positions())
    assert np.allclose(ee_before, world.ee_pose())


def test_gripper_frame_convention(world: SimWorld) -> None:
    """Link 11 is between the finger tips, its +y is the closing axis, +z points past the fingers."""
    import pybullet as p

    ee = world.ee_pose()
    body = world._require()[1].body_id
    left = np.array(p.getLinkState(body, 9, computeForwardKinematics=True, physicsClientId=world.client)[4])
    right = np.array(p.getLinkState(body, 10, computeForwardKinematics=True, physicsClientId=world.client)[4])
    across = (left - right) / np.linalg.norm(left - right)
    assert abs(float(across @ ee[:3, 1])) > 0.99  # fingers separate along gripper y
    hand_to_tip = ee[:3, 3] - (left + right) / 2.0
    assert float(hand_to_tip @ ee[:3, 2]) > 0.0  # +z points from the palm towards the tips


def test_world_usable_from_worker_thread(world: SimWorld) -> None:
    out: list[tuple[bool, str]] = []
    t = threading.Thread(target=lambda: out.append(world.reachability_check(_pose((0.5, 0.0, 0.15)))))
    t.start()
    t.join(10)
    assert out and out[0][0] is True
