"""A world driven from worker threads (as the console's GUI does) sees the live physics state."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pybullet as p

from sim import SceneSpec, SimWorld


def test_render_from_other_threads_is_not_stale() -> None:
    # Regression: with the EGL plugin a render from a thread other than the creator returned the
    # image of an earlier frame. The world now runs all pybullet calls on its own thread.
    world = SimWorld(SceneSpec(seed=4, num_objects=2))
    try:
        with ThreadPoolExecutor(2) as pool:
            before = pool.submit(world.render).result()
            target = world.objects[0].object_id
            body = world.body_id(target)
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=world.client)
            p.resetBasePositionAndOrientation(
                body, [pos[0], pos[1] + 0.12, pos[2]], orn, physicsClientId=world.client
            )
            after = pool.submit(world.render).result()
        ys0, xs0 = np.nonzero(before.segmentation == target)
        ys1, xs1 = np.nonzero(after.segmentation == target)
        assert len(xs0) and len(xs1)
        shift = np.hypot(xs1.mean() - xs0.mean(), ys1.mean() - ys0.mean())
        assert shift > 20, f"object moved 12 cm but its mask moved only {shift:.1f} px"
    finally:
        world.close()


def test_close_is_idempotent_and_calls_after_close_fail_clearly() -> None:
    world = SimWorld(SceneSpec(seed=1, num_objects=1))
    world.close()
    world.close()
    try:
        world.render()
    except RuntimeError as exc:
        assert "closed" in str(exc)
    else:
        raise AssertionError("render after close must fail")


def test_fixture_boxes_cover_robot_and_tray_but_not_objects() -> None:
    from perception import ProposalConfig, propose_objects

    world = SimWorld(SceneSpec(seed=3, num_objects=4))
    try:
        frame = world.render()
        assert frame.segmentation is not None
        boxes = world.fixture_boxes()
        plain = propose_objects(frame)
        masked = propose_objects(frame, ProposalConfig(exclude_boxes=boxes))
        # Without the mask the robot and the tray show up as extra "objects"; with it, each
        # proposal is one of the scene's objects (by the sim's segmentation) and every object is
        # proposed. (Over-segmentation of thin parts, e.g. a teddy's arm, is the perception issue's.)
        assert len(plain.proposals) > len(world.objects)
        owners = []
        for proposal in masked.proposals:
            ids = frame.segmentation[proposal.mask]
            assert (ids >= 0).mean() > 0.9, "a fixture survived the mask"
            owners.append(int(np.bincount(ids[ids >= 0]).argmax()))
        assert set(owners) == {o.object_id for o in world.objects}
    finally:
        world.close()
