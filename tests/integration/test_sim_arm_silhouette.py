"""In the sim: the arm's silhouette lies on the arm with the true camera pose and slides off it with a
wrong one, and reporting the true pose again (as calibrating does) puts it back."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest
from scipy.spatial.transform import Rotation

from core.geometry import pose_matrix
from pipeline.silhouette import ArmSilhouette, depth_agreement, silhouette_miss
from sim import SceneSpec, SimWorld
from tests.support.cells import crafted_world

WRONG_BY = pose_matrix([0.02, 0.0, 0.0], Rotation.from_euler("y", 3.0, degrees=True).as_matrix())
"""A camera pose 2 cm and 3 degrees off, in the camera's own frame: a calibration gone wrong."""


@pytest.fixture(scope="module")
def world() -> Iterator[SimWorld]:
    w = crafted_world()
    yield w
    w.close()


def _misses(world: SimWorld, renderer: ArmSilhouette, truth: np.ndarray) -> tuple[float, float]:
    """The silhouette drawn on a fresh frame (through the pose it carries): its share off the arm's true
    pixels, and off the pixels where the camera's depth agrees with the model's."""
    frame = world.capture()
    drawn = renderer.render(world.joint_names(), world.joint_positions(), frame.intrinsics, frame.cam_to_world)
    assert drawn.pixel_count > 0.5 * np.count_nonzero(truth)  # the arm is in view, drawn whole or shifted
    return silhouette_miss(drawn.mask, truth), silhouette_miss(drawn.mask, depth_agreement(drawn, frame.depth))


def test_the_silhouette_fits_with_the_true_pose_and_slides_off_with_a_wrong_one(world: SimWorld) -> None:
    truth = world.true_arm_mask()
    assert np.count_nonzero(truth) > 2000
    with ArmSilhouette(world.describe_arm()) as renderer:
        right, right_by_depth = _misses(world, renderer, truth)
        assert right <= 0.1 and right_by_depth <= 0.1

        world.report_camera_pose(world.true_camera_pose @ WRONG_BY)
        wrong, wrong_by_depth = _misses(world, renderer, truth)
        assert wrong >= 0.3 and wrong >= right + 0.25
        assert wrong_by_depth >= 0.3  # without ground truth, the camera's depth tells it too

        world.report_camera_pose(world.true_camera_pose)  # what a calibration's answer does
        fixed, fixed_by_depth = _misses(world, renderer, truth)
        assert fixed == pytest.approx(right, abs=1e-9) and fixed_by_depth == pytest.approx(right_by_depth, abs=0.02)
    world.report_camera_pose(None)


def test_the_true_arm_mask_leaves_what_frames_carry_alone(world: SimWorld) -> None:
    before = world.capture()
    truth = world.true_arm_mask()
    after = world.capture()
    assert before.segmentation is not None and after.segmentation is not None
    assert (before.segmentation[truth] == -1).all()  # frames label objects only; the robot stays -1
    assert np.array_equal(before.segmentation, after.segmentation)
    assert np.array_equal(before.rgb, after.rgb)


def test_the_true_arm_mask_follows_the_arm() -> None:
    with SimWorld(SceneSpec(seed=5, num_objects=1)) as w:
        at_home = w.true_arm_mask()
        names = w.joint_names()
        q = w.joint_positions()
        q[names.index("panda_joint2")] += 0.4  # the arm leans forward, into the camera's view
        w.run_in_sim(lambda client, robot: _set_joints(client, robot, names, q))
        moved = w.true_arm_mask()
        with ArmSilhouette(w.describe_arm()) as renderer:
            frame = w.capture()
            drawn = renderer.render(names, w.joint_positions(), frame.intrinsics, frame.cam_to_world)
        assert silhouette_miss(moved, at_home) > 0.2  # the truth moved with the arm
        assert silhouette_miss(drawn.mask, moved) <= 0.1  # and the silhouette with it


def _set_joints(client: int, robot: int, names: list[str], q: np.ndarray) -> None:
    by_name = {p.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
               for j in range(p.getNumJoints(robot, physicsClientId=client))}
    for name, value in zip(names, q, strict=True):
        p.resetJointState(robot, by_name[name], float(value), 0.0, physicsClientId=client)


def test_calibrating_a_moved_camera_puts_the_silhouette_back_on_the_arm() -> None:
    """The whole check as an operator meets it: the camera was moved (2 cm, 3 degrees) and the cell still
    reports where it was, so the silhouette slides off; an eye-to-hand calibration of that camera, given to
    the cell, puts the silhouette back on the arm."""
    from calibration.cli import camera_pose_of
    from calibration.sim import SimCalibrationConfig, run_sim_calibration
    from core.camera_pose import apply_camera_pose
    from sim.camera import CameraConfig, camera_at, camera_pose

    believed = camera_pose(CameraConfig())
    moved = camera_at(CameraConfig(), believed @ WRONG_BY)
    result = run_sim_calibration(SimCalibrationConfig(seed=21, poses=8, camera=moved, use_egl=False))
    with SimWorld(SceneSpec(seed=21, num_objects=1), camera=moved, use_egl=False, reported_camera_pose=believed) as w:
        truth = w.true_arm_mask()
        with ArmSilhouette(w.describe_arm()) as renderer:
            before, _ = _misses(w, renderer, truth)
            apply_camera_pose(w, camera_pose_of(result))
            after, after_by_depth = _misses(w, renderer, truth)
    assert before >= 0.3
    assert after <= 0.1 and after_by_depth <= 0.1
