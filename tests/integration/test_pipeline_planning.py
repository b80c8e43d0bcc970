"""The pick pipeline's planning half over a sim cell: the one place that decides the viewpoint,
the fixture masking of ground-truth targets, and who owns the grasp planner's cache."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from core.frames import RGBDFrame
from core.grasp import GraspCandidate
from core.pointcloud import depth_to_points
from manipulation import GraspPlanner
from pipeline import GraspTarget, PickPipeline
from sim import SceneSpec, SimWorld


@pytest.fixture(scope="module")
def world() -> Iterator[SimWorld]:
    w = SimWorld(SceneSpec(seed=11, entries=("red_cube_small", "green_box_small")), use_egl=False)
    yield w
    w.close()


def _target(pipeline: PickPipeline, object_id: int = 0) -> tuple[RGBDFrame, GraspTarget]:
    frame = pipeline.observe()
    assert frame.segmentation is not None
    return frame, pipeline.target_from_mask(frame, frame.segmentation == object_id)


def _same(a: list[GraspCandidate], b: list[GraspCandidate]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.pose, y.pose) and (x.width, x.approach, x.score, x.score_parts, x.refusal, x.object_id)
        == (y.width, y.approach, y.score, y.score_parts, y.refusal, y.object_id)
        for x, y in zip(a, b, strict=True)
    )


def test_plan_orients_normals_by_the_camera(world: SimWorld) -> None:
    pipeline = PickPipeline(world)
    frame, target = _target(pipeline)
    grasps = pipeline.plan(frame, target, object_id=0)
    camera = frame.cam_to_world[:3, 3]
    assert np.array_equal(grasps.viewpoint, camera) and grasps.viewpoint is not camera
    assert grasps.valid() and grasps.target is target
    # exactly what a planner of its own gives with the camera as viewpoint and the cell's reach
    alone = GraspPlanner().plan(target.object_points, target.scene_points, world.table_height,
                                reachability=world.reachability_check, object_id=0, viewpoint=camera)
    assert _same(grasps.candidates, alone)
    # the pipeline's planner holds the context it planned with: the camera's, not a viewpoint-less one
    ctx = pipeline.planner.context(target.object_points, target.scene_points, world.table_height, camera)
    assert pipeline.planner.cached_contexts == 1
    assert pipeline.planner.context(target.object_points, target.scene_points, world.table_height) is not ctx


def test_rescore_checks_with_the_plans_viewpoint(world: SimWorld) -> None:
    pipeline = PickPipeline(world)
    frame, target = _target(pipeline)
    grasps = pipeline.plan(frame, target, object_id=0)
    best = grasps.valid()[0]
    again = pipeline.rescore(grasps, best.pose, object_id=0)
    assert (again.score, again.score_parts, again.refusal) == (best.score, best.score_parts, best.refusal)
    assert pipeline.planner.cached_contexts == 1  # re-scoring reused the plan's context


def test_each_pipeline_owns_its_planner_unless_given_one(world: SimWorld) -> None:
    first, second = PickPipeline(world), PickPipeline(world)
    assert first.planner is not second.planner
    frame, target = _target(first)
    first.plan(frame, target, object_id=0)
    assert first.planner.cached_contexts == 1 and second.planner.cached_contexts == 0
    shared = GraspPlanner()
    assert PickPipeline(world, planner=shared).planner is shared


def test_target_from_mask_masks_fixtures_and_thins_the_scene(world: SimWorld) -> None:
    pipeline = PickPipeline(world, max_scene_points=5000)
    frame, target = _target(pipeline)
    assert frame.segmentation is not None
    points, valid = depth_to_points(frame)
    mask = frame.segmentation == 0
    assert np.array_equal(target.object_points, points[valid & mask])  # the object is never a fixture
    assert np.array_equal(target.pick_target.mask, mask) and target.proposal_id is None
    assert len(target.scene_points) == 5000
    for lo, hi in world.fixture_boxes():
        inside = np.all((target.scene_points >= lo) & (target.scene_points <= hi), axis=1)
        assert not inside.any(), "a fixture point reached the planner"
    again = pipeline.target_from_mask(frame, mask)
    assert np.array_equal(again.scene_points, target.scene_points)  # seeded: the same thinning every time
    other = pipeline.target_from_mask(frame, mask, seed=1)
    assert not np.array_equal(other.scene_points, target.scene_points)


def test_pipeline_without_a_detector_plans_but_does_not_detect(world: SimWorld) -> None:
    pipeline = PickPipeline(world)
    with pytest.raises(RuntimeError, match="no detector"):
        pipeline.detect(pipeline.observe(), "red cube")
