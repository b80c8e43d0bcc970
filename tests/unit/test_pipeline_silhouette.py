"""The arm's silhouette without a sim: the camera model round-trips, the renderer puts the arm where
the pinhole model does, and the score and the drawing do what they say."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from core.frames import CameraIntrinsics
from core.geometry import (
    cam_to_world_to_opengl_view,
    opengl_projection_from_intrinsics,
    opengl_view_to_cam_to_world,
    transform_points,
)
from core.palette import ARM_SILHOUETTE_COLOUR
from pipeline.silhouette import ArmSilhouette, draw_silhouette, silhouette_miss, silhouette_outline
from sim.camera import CameraConfig, camera_pose, intrinsics_from_projection
from sim.robot import HOME_CONFIGURATION, panda_description

INTRINSICS = (
    CameraIntrinsics(640, 480, 461.0, 461.0, 319.5, 239.5),
    CameraIntrinsics(640, 480, 605.2, 604.8, 331.7, 244.1),  # a real camera's: off-centre, not square
    CameraIntrinsics(320, 200, 250.0, 270.0, 150.25, 110.75),
)


@pytest.mark.parametrize("k", INTRINSICS)
def test_projection_from_intrinsics_inverts_intrinsics_from_projection(k: CameraIntrinsics) -> None:
    projection = opengl_projection_from_intrinsics(k.width, k.height, k.fx, k.fy, k.cx, k.cy, 0.05, 4.0)
    back = intrinsics_from_projection(projection, k.width, k.height)
    assert (back.width, back.height) == (k.width, k.height)
    np.testing.assert_allclose([back.fx, back.fy, back.cx, back.cy], [k.fx, k.fy, k.cx, k.cy], rtol=0, atol=1e-9)


def test_projection_from_the_sims_intrinsics_is_the_sims_projection() -> None:
    config = CameraConfig()
    client = p.connect(p.DIRECT)
    try:
        projection = config.projection_matrix(client)
    finally:
        p.disconnect(client)
    k = intrinsics_from_projection(projection, config.width, config.height)
    rebuilt = opengl_projection_from_intrinsics(k.width, k.height, k.fx, k.fy, k.cx, k.cy, config.near, config.far)
    np.testing.assert_allclose(rebuilt, projection, atol=1e-6)  # pybullet's matrix is float32


def test_view_matrix_round_trips_with_cam_to_world() -> None:
    pose = camera_pose(CameraConfig())
    back = opengl_view_to_cam_to_world(cam_to_world_to_opengl_view(pose))
    np.testing.assert_allclose(back, pose, atol=1e-12)


@pytest.fixture(scope="module")
def silhouette() -> Iterator[ArmSilhouette]:
    with ArmSilhouette(panda_description()) as renderer:
        yield renderer


ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))


ARM_VIEW = CameraConfig(eye=(1.4, 0.6, 0.9), target=(0.15, 0.0, 0.45))
"""A camera that sees the whole arm at home (the sim's default camera looks at the table below it)."""


def _link_positions(joints: tuple[float, ...]) -> dict[str, np.ndarray]:
    """Every link's origin at ``joints``, by forward kinematics in a client of the test's own."""
    arm = panda_description()
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(arm.urdf), useFixedBase=True, physicsClientId=client)
        infos = [p.getJointInfo(robot, j, physicsClientId=client) for j in range(p.getNumJoints(robot, physicsClientId=client))]
        by_name = {info[1].decode(): j for j, info in enumerate(infos)}
        for name, value in zip(ARM_JOINTS, joints, strict=True):
            p.resetJointState(robot, by_name[name], value, physicsClientId=client)
        return {
            info[12].decode(): np.asarray(
                p.getLinkState(robot, j, computeForwardKinematics=True, physicsClientId=client)[4], dtype=np.float64)
            for j, info in enumerate(infos)
        }
    finally:
        p.disconnect(client)


def _pixel(k: CameraIntrinsics, cam_to_world: np.ndarray, world_point: np.ndarray) -> tuple[int, int]:
    x, y, z = transform_points(np.linalg.inv(cam_to_world), world_point[None, :])[0]
    return round(k.fx * x / z + k.cx), round(k.fy * y / z + k.cy)


@pytest.mark.parametrize("k", INTRINSICS[:2])
def test_the_silhouette_covers_the_pixels_the_pinhole_model_gives_the_links(
        silhouette: ArmSilhouette, k: CameraIntrinsics) -> None:
    pose = camera_pose(ARM_VIEW)
    drawn = silhouette.render(ARM_JOINTS, HOME_CONFIGURATION, k, pose)
    assert drawn.mask.shape == (k.height, k.width) and drawn.pixel_count > 1000
    world_to_cam = np.linalg.inv(pose)
    checked = 0
    for name, origin in _link_positions(HOME_CONFIGURATION).items():
        if name == "panda_grasptarget":  # a frame between the fingers, on no mesh
            continue
        u, v = _pixel(k, pose, origin)
        assert 3 <= u < k.width - 3 and 3 <= v < k.height - 3, f"{name} out of the test camera's view"
        window = (slice(v - 3, v + 4), slice(u - 3, u + 4))
        assert drawn.mask[window].any(), f"{name}: no silhouette at its pixel ({u}, {v})"
        # The surface the model shows there is the link's own or a link in front of it: never behind.
        z = transform_points(world_to_cam, origin[None, :])[0, 2]
        assert 0.0 < np.nanmin(drawn.depth[window]) < z + 0.01, name
        checked += 1
    assert checked >= 8


def test_moving_the_principal_point_moves_the_silhouette_by_as_many_pixels(silhouette: ArmSilhouette) -> None:
    k, pose = INTRINSICS[0], camera_pose(ARM_VIEW)
    centred = silhouette.render(ARM_JOINTS, HOME_CONFIGURATION, k, pose).mask
    shift = 20
    moved_k = CameraIntrinsics(k.width, k.height, k.fx, k.fy, k.cx + shift, k.cy - shift)
    moved = silhouette.render(ARM_JOINTS, HOME_CONFIGURATION, moved_k, pose).mask
    expected = np.zeros_like(centred)
    expected[: -shift, shift:] = centred[shift:, : -shift]
    overlap = np.count_nonzero(expected & moved) / np.count_nonzero(expected | moved)
    assert overlap > 0.97


def test_joints_move_the_silhouette_and_bad_joints_are_refused(silhouette: ArmSilhouette) -> None:
    k, pose = INTRINSICS[0], camera_pose(ARM_VIEW)
    home = silhouette.render(ARM_JOINTS, HOME_CONFIGURATION, k, pose).mask
    turned = np.array(HOME_CONFIGURATION, dtype=np.float64)
    turned[0] += 0.5  # the arm above its base swings about it
    swung = silhouette.render(ARM_JOINTS, turned, k, pose).mask
    assert silhouette_miss(swung, home) > 0.15
    again = silhouette.render(ARM_JOINTS, HOME_CONFIGURATION, k, pose).mask
    assert np.array_equal(again, home)  # each render poses every joint it is given: nothing lingers
    with pytest.raises(ValueError, match="no movable joints"):
        silhouette.render(("elbow",), [0.0], k, pose)
    with pytest.raises(ValueError, match="joint names"):
        silhouette.render(ARM_JOINTS, [0.0], k, pose)


def test_the_miss_is_the_share_of_the_silhouette_off_the_observed_mask() -> None:
    silhouette = np.zeros((40, 40), bool)
    silhouette[10:20, 10:20] = True
    observed = np.zeros_like(silhouette)
    observed[10:20, 13:30] = True  # covers columns 13..19 of the silhouette's 10..19
    assert silhouette_miss(silhouette, observed) == pytest.approx(3 / 10)
    assert silhouette_miss(silhouette, silhouette) == 0.0
    assert silhouette_miss(silhouette, ~silhouette) == 1.0
    assert silhouette_miss(np.zeros_like(silhouette), observed) == 0.0
    with pytest.raises(ValueError, match="differ in size"):
        silhouette_miss(silhouette, observed[:-1])


def test_draw_silhouette_outlines_and_tints_the_mask_only() -> None:
    rgb = np.full((30, 30, 3), 100, np.uint8)
    mask = np.zeros((30, 30), bool)
    mask[5:25, 8:22] = True
    drawn = draw_silhouette(rgb, mask, fill_alpha=0.5, outline_px=2)
    outline = silhouette_outline(mask, 2)
    assert outline[5, 15] and outline[6, 15] and not outline[7, 15] and not outline[15, 15]
    assert (drawn[outline] == ARM_SILHOUETTE_COLOUR).all()
    inside = mask & ~outline
    tint = ((100 + np.array(ARM_SILHOUETTE_COLOUR, np.float32)) / 2).astype(np.uint8)
    assert (drawn[inside] == tint).all()
    assert (drawn[~mask] == rgb[~mask]).all()
    assert (rgb == 100).all()  # a copy: the frame's pixels are untouched
