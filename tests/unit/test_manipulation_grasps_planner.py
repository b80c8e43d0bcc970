"""Grasp planner on crafted clouds: a cube on a table at z=0, a too-wide box, a crowded cube."""

from __future__ import annotations

import numpy as np
import pytest

from manipulation import (
    GraspCandidate,
    GraspPlanner,
    GraspPlannerConfig,
    PandaGripper,
    PlanError,
    make_pick_plan,
    plan_grasps,
    rescore,
)
from tests.support.clouds import box_surface, table_points

SCORE_KEYS = {"width_fit", "contact_depth", "clearance", "approach", "reach", "antipodal", "balance"}


CUBE_CENTER = np.array([0.5, 0.0, 0.025])


@pytest.fixture(scope="module")
def cube() -> np.ndarray:
    return box_surface(CUBE_CENTER, 0.05)


def test_cube_best_is_top_down_centred(cube):
    grasps = plan_grasps(cube, table_points(), 0.0)
    assert grasps and all(isinstance(g, GraspCandidate) for g in grasps)
    best = grasps[0]
    assert best.valid, best.summary()
    assert best.approach == "top"
    np.testing.assert_allclose(best.approach_direction, [0, 0, -1], atol=1e-9)
    assert np.linalg.norm(best.position[:2] - CUBE_CENTER[:2]) < 0.01
    assert 0.05 <= best.width <= 0.06 + 1e-9
    # fingertips reach down into the cube but stay above the table
    assert 0.01 <= best.position[2] < 0.05
    assert set(best.score_parts) == SCORE_KEYS
    assert all(0.0 <= v <= 1.0 for v in best.score_parts.values())
    assert 0.0 <= best.score <= 1.0
    # the gripper frame is a proper rotation
    R = best.pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_ranking_valid_first_then_by_score(cube):
    grasps = plan_grasps(cube, None, 0.0)
    flags = [g.valid for g in grasps]
    assert flags == sorted(flags, reverse=True)
    valid = [g.score for g in grasps if g.valid]
    assert valid == sorted(valid, reverse=True)
    approaches = {g.approach for g in grasps}
    assert approaches == {"top", "side"}
    # antipodal pairs from the normals (top-down and side) on top of 8 centred yaws and the
    # side grasps from 4 directions; near-duplicates dropped
    assert sum(g.approach == "top" for g in grasps) > 8
    assert sum(g.approach == "side" for g in grasps) > 8
    poses = [g.pose for g in grasps]
    for i, a in enumerate(poses):
        for b in poses[i + 1:]:
            assert not (np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.004 and abs(a[:3, 1] @ b[:3, 1]) > 0.985
                        and a[:3, 2] @ b[:3, 2] > 0.985)


def test_diagonal_closing_scores_lower(cube):
    tops = [g for g in plan_grasps(cube, None, 0.0) if g.approach == "top"]
    aligned = max(tops, key=lambda g: g.score)
    diagonal = min(tops, key=lambda g: g.score_parts["antipodal"])
    assert diagonal.score_parts["antipodal"] < aligned.score_parts["antipodal"]
    assert diagonal.width > aligned.width


def test_wide_box_every_candidate_refused_for_width():
    box = box_surface([0.5, 0.0, 0.06], 0.12)
    grasps = plan_grasps(box, None, 0.0)
    assert grasps
    across_a_face = [g for g in grasps if np.abs(g.pose[:3, 1]).max() > 0.99]
    assert len(across_a_face) >= 8
    for g in across_a_face:
        assert not g.valid
        assert "across the closing axis; the gripper opens 8.0 cm" in str(g.refusal), g.refusal
        assert g.score_parts["width_fit"] == 0.0
    assert any("object is 12.0 cm across" in str(g.refusal) for g in across_a_face)
    # what may pass is a pinch across a corner: never a good grasp
    for g in grasps:
        if g.valid:
            assert np.abs(g.pose[:3, 1]).max() < 0.9 and g.score < 0.8, g.summary()


def test_neighbour_blocks_grasps_on_that_side(cube):
    # a tall box right beside the cube on +y: 1 cm gap
    neighbour = box_surface([0.5, 0.0625, 0.05], [0.05, 0.05, 0.10])
    grasps = plan_grasps(cube, np.vstack([neighbour, table_points()]), 0.0)
    refused_scene = [g for g in grasps if g.refusal and "another object" in str(g.refusal)]
    assert refused_scene, "nothing was refused for hitting the neighbour"
    # every top-down grasp whose finger or palm swings toward +y is blocked
    for g in grasps:
        if g.approach == "top" and abs(g.pose[1, 1]) > 0.5:  # closing axis mostly along y
            assert not g.valid and "another object" in str(g.refusal)
        if g.approach == "side" and g.approach_direction[1] < -0.5:  # approaching from the neighbour's side
            assert not g.valid
    best = grasps[0]
    assert best.valid
    # the best remaining grasp closes along x (fingers do not go between the cube and the neighbour)
    assert abs(best.pose[0, 1]) > 0.9 or best.approach == "side"
    boxes = PandaGripper().finger_boxes(best.pose, PandaGripper().max_width)  # fingers approach fully open
    for name, box in zip(("left finger", "right finger", "palm"), boxes, strict=True):
        center, rotation, extents = box
        local = (neighbour - center) @ rotation
        assert not (np.abs(local) <= extents / 2).all(axis=1).any(), name


@pytest.mark.parametrize("approach_opening", [None, 0.05])
def test_batched_checks_match_one_pose_at_a_time(cube, approach_opening):
    # a neighbour 1 cm away (collisions, clearance below 1) and, with a fixed approach opening, a
    # different opening per pose: the batched pass must give each pose what a lone check gives
    neighbour = box_surface([0.5, 0.0625, 0.05], [0.05, 0.05, 0.10])
    scene = np.vstack([neighbour, table_points()])
    config = GraspPlannerConfig(approach_opening=approach_opening)
    planner = GraspPlanner(config)
    grasps = planner.plan(cube, scene, 0.0)
    assert any(g.valid for g in grasps) and any("another object" in str(g.refusal) for g in grasps)
    assert any(0.0 < g.score_parts["clearance"] < 1.0 for g in grasps)
    if approach_opening is not None:
        assert len({round(g.width, 6) for g in grasps}) > 1
    for g in grasps:
        alone = planner.rescore(g.pose, cube, scene, 0.0)
        assert (alone.score, alone.refusal, alone.width, alone.score_parts) == (g.score, g.refusal, g.width, g.score_parts)


def test_clearance_lower_when_crowded(cube):
    free = plan_grasps(cube, None, 0.0)[0]
    across = free.pose[:3, 0]  # beside the pads, away from the closing axis; lower than the palm
    nearby = box_surface(CUBE_CENTER + across * 0.07, 0.05)
    crowded = rescore(free.pose, cube, nearby, 0.0)
    assert free.score_parts["clearance"] == 1.0
    assert crowded.valid
    assert crowded.score_parts["clearance"] < 1.0
    assert crowded.score < free.score


def test_unreachable_callback_refuses_with_its_reason(cube):
    calls = []

    def reach(pose):
        calls.append(pose)
        return (False, "IK failed: 12 cm beyond the arm's reach")

    config = GraspPlannerConfig()
    grasps = plan_grasps(cube, None, 0.0, reachability=reach, config=config)
    assert calls and all(np.asarray(p).shape == (4, 4) for p in calls)
    # asked for the best geometric candidates only, a bounded number of times per approach label
    assert config.max_reach_checks is not None and len(calls) <= 2 * config.max_reach_checks
    assert grasps and all(not g.valid for g in grasps)
    asked = [g for g in grasps if g.score_parts["reach"] == 0.0]
    assert len(asked) == len(calls)
    assert all(g.refusal == "IK failed: 12 cm beyond the arm's reach" for g in asked)
    # the rest were refused by a geometric check before the callback was asked
    assert all(g.refusal and "IK failed" not in str(g.refusal) for g in grasps if g.score_parts["reach"] == 1.0)


def test_reachability_only_side(cube):
    def reach(pose):
        ok = pose[2, 2] > -0.5  # refuse top-down
        return ok, "" if ok else "wrist limit"

    grasps = plan_grasps(cube, None, 0.0, reachability=reach)
    assert grasps[0].valid and grasps[0].approach == "side"
    assert any(g.refusal == "wrist limit" for g in grasps)


def test_workspace_box(cube):
    config = GraspPlannerConfig(workspace_min=(-0.2, -0.5, -0.1), workspace_max=(0.3, 0.5, 1.0))
    grasps = plan_grasps(cube, None, 0.0, config=config)
    assert all("outside the workspace" in str(g.refusal) for g in grasps)


def test_short_object_keeps_fingertips_above_table():
    flat = box_surface([0.5, 0.0, 0.01], [0.04, 0.04, 0.02])
    tops = [g for g in plan_grasps(flat, table_points(), 0.0) if g.approach == "top"]
    for g in tops:
        assert g.position[2] >= 0.01 - 1e-9
    best = max(tops, key=lambda g: g.score)
    assert best.valid
    assert best.score_parts["contact_depth"] < 1.0


def test_rescore_reproduces_planned_scores(cube):
    scene = table_points()
    def reach(pose):
        return True, ""
    grasps = plan_grasps(cube, scene, 0.0, reachability=reach, object_id=7)
    for g in grasps[:6]:
        again = rescore(g.pose, cube, scene, 0.0, reachability=reach, object_id=7)
        assert again.score == pytest.approx(g.score, abs=1e-12)
        assert again.score_parts == pytest.approx(g.score_parts, abs=1e-12)
        assert again.width == pytest.approx(g.width)
        assert again.refusal == g.refusal
        assert again.approach == g.approach
        assert again.object_id == 7


def test_rescore_into_table_refused(cube):
    best = plan_grasps(cube, None, 0.0)[0]
    pose = best.pose.copy()
    pose[2, 3] -= 0.20
    moved = rescore(pose, cube, table_points(), 0.0)
    assert not moved.valid
    assert "table" in str(moved.refusal)
    assert moved.score_parts["clearance"] == 0.0


def test_rescore_off_centre_needs_wider_opening(cube):
    best = plan_grasps(cube, None, 0.0)[0]
    pose = best.pose.copy()
    pose[:3, 3] += pose[:3, 1] * 0.01  # 1 cm along the closing axis
    moved = rescore(pose, cube, None, 0.0)
    assert moved.width == pytest.approx(best.width + 0.02, abs=1e-6)
    assert moved.score_parts["width_fit"] < best.score_parts["width_fit"]
    # far off: the fingers land on the cube
    pose[:3, 3] += pose[:3, 1] * 0.03
    far = rescore(pose, cube, None, 0.0)
    assert not far.valid


def test_rescore_miss_refused(cube):
    best = plan_grasps(cube, None, 0.0)[0]
    pose = best.pose.copy()
    pose[:3, 3] += np.array([0.3, 0.0, 0.0])
    miss = rescore(pose, cube, None, 0.0)
    assert not miss.valid and "misses" in str(miss.refusal)


def test_rescore_on_large_scene_runs(cube):
    rng = np.random.default_rng(0)
    scene = np.vstack([table_points(half=0.5, spacing=0.007), rng.uniform([0.2, -0.4, 0], [0.8, 0.4, 0.2], (2000, 3))])
    assert len(scene) >= 20000
    best = plan_grasps(cube, scene, 0.0)[0]
    again = rescore(best.pose, cube, scene, 0.0)
    assert again.score == pytest.approx(best.score)


def test_scene_including_target_points_is_fine(cube):
    without = plan_grasps(cube, table_points(), 0.0)
    with_target = plan_grasps(cube, np.vstack([table_points(), cube]), 0.0)
    assert [g.score for g in without] == pytest.approx([g.score for g in with_target])
    assert [g.refusal for g in without] == [g.refusal for g in with_target]


def test_bad_inputs():
    with pytest.raises(ValueError, match="empty"):
        plan_grasps(np.zeros((0, 3)), None, 0.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        plan_grasps(np.zeros((5, 2)), None, 0.0)
    with pytest.raises(ValueError, match="4x4"):
        rescore(np.eye(3), box_surface(CUBE_CENTER, 0.05), None, 0.0)


# --- plan ------------------------------------------------------------------------------------------


def test_make_pick_plan(cube):
    best = plan_grasps(cube, None, 0.0)[0]
    plan = make_pick_plan(best, np.array([0.3, 0.4, 0.15]))
    assert plan.grasp is best
    assert plan.pre_grasp_distance == 0.10 and plan.lift_height == 0.20
    np.testing.assert_allclose(plan.place_position, [0.3, 0.4, 0.15])
    np.testing.assert_allclose(plan.pre_grasp_pose[:3, 3], best.position + np.array([0, 0, 0.10]))
    np.testing.assert_allclose(plan.lift_pose[:3, 3], best.position + np.array([0, 0, 0.20]))
    assert plan.open_width == pytest.approx(PandaGripper().max_width)
    assert make_pick_plan(best, np.zeros(3), open_width=0.07).open_width == pytest.approx(0.07)


def test_make_pick_plan_refusals(cube):
    wide = next(g for g in plan_grasps(box_surface([0.5, 0, 0.06], 0.12), None, 0.0) if not g.valid)
    with pytest.raises(PlanError, match=r"gripper opens 8\.0 cm"):
        make_pick_plan(wide, np.zeros(3))
    with pytest.raises(PlanError, match="never to a refusal"):
        make_pick_plan(wide, np.zeros(3), override_refusal=True)

    best = plan_grasps(cube, None, 0.0)[0]
    low = GraspCandidate(best.pose, best.width, best.approach, 0.1, dict(best.score_parts))
    with pytest.raises(PlanError, match="below"):
        make_pick_plan(low, np.zeros(3))
    plan = make_pick_plan(low, np.zeros(3), override_refusal=True)
    assert plan.grasp is low
    with pytest.raises(PlanError, match="place position"):
        make_pick_plan(best, [1.0, 2.0])
    with pytest.raises(PlanError, match="lift_height"):
        make_pick_plan(best, np.zeros(3), lift_height=-1)


def test_rotated_bar_closed_across_its_narrow_side():
    from core.geometry import rotation_about_z

    bar = box_surface([0, 0, 0.025], [0.03, 0.12, 0.05])
    yaw = np.deg2rad(30)
    bar = bar @ rotation_about_z(yaw).T + np.array([0.5, 0.0, 0.0])
    best = plan_grasps(bar, None, 0.0)[0]
    assert best.valid
    closing = best.pose[:3, 1]
    narrow = rotation_about_z(yaw)[:, 0]
    assert abs(closing @ narrow) > 0.99
    assert best.width == pytest.approx(0.04, abs=0.005)


def test_collision_checked_with_fingers_fully_open(cube):
    # a low block 2 cm from the cube's +y face: clear of fingers opened to 6 cm, not of fingers at 8 cm
    block = box_surface([0.5, 0.025 + 0.02 + 0.01, 0.01], [0.04, 0.02, 0.02])
    top_y = [g for g in plan_grasps(cube, block, 0.0) if g.approach == "top" and abs(g.pose[1, 1]) > 0.99]
    assert top_y and all("another object" in str(g.refusal) for g in top_y)
    narrow = GraspPlannerConfig(approach_opening=0.0)  # approach at the grasp width
    top_y = [g for g in plan_grasps(cube, block, 0.0, config=narrow) if g.approach == "top" and abs(g.pose[1, 1]) > 0.99]
    assert top_y and all(g.valid for g in top_y)


# ------------------------------------------------------------------------------ the planner object
def _same(a: list[GraspCandidate], b: list[GraspCandidate]) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.pose, y.pose) and (x.width, x.approach, x.score, x.score_parts, x.refusal, x.object_id)
        == (y.width, y.approach, y.score, y.score_parts, y.refusal, y.object_id)
        for x, y in zip(a, b, strict=True)
    )


def test_planner_caches_per_instance(cube):
    first, second = GraspPlanner(), GraspPlanner()
    scene = table_points()
    planned = first.plan(cube, scene, 0.0, object_id=2)
    assert first.cached_contexts == 1 and second.cached_contexts == 0  # two planners share nothing
    ctx = first.context(cube, scene, 0.0)
    assert first.context(cube, scene, 0.0) is ctx and second.context(cube, scene, 0.0) is not ctx
    assert second.cached_contexts == 1
    # the same numbers with or without a cache hit, and from the one-off free function
    assert _same(first.plan(cube, scene, 0.0, object_id=2), planned)
    assert _same(second.plan(cube, scene, 0.0, object_id=2), planned)
    assert _same(plan_grasps(cube, scene, 0.0, object_id=2), planned)
    first.clear_cache()
    assert first.cached_contexts == 0 and second.cached_contexts == 1


def test_planner_cache_is_keyed_on_contents_viewpoint_and_settings(cube):
    planner = GraspPlanner(max_cached_contexts=2)
    ctx = planner.context(cube, None, 0.0)
    assert planner.context(cube.copy(), None, 0.0) is ctx  # same contents, another array
    assert planner.context(cube, None, 0.0, viewpoint=[0.5, 0.0, 1.0]) is not ctx
    assert planner.cached_contexts == 2
    planner.config.voxel_size = 0.004  # a changed knob is a new context
    assert planner.context(cube, None, 0.0) is not ctx
    assert planner.cached_contexts == 2  # bounded: the oldest went
    uncached = GraspPlanner(max_cached_contexts=0)
    uncached.plan(cube, None, 0.0)
    assert uncached.cached_contexts == 0


def test_no_module_level_caches():
    """What the planner caches lives on a planner: no module of the package holds a mutable container."""
    import importlib
    import pkgutil

    import manipulation

    for info in pkgutil.walk_packages(manipulation.__path__, "manipulation."):
        module = importlib.import_module(info.name)
        held = {k: type(v).__name__ for k, v in vars(module).items()
                if k != "__all__" and isinstance(v, dict | list | set | bytearray) and not k.startswith("__")}
        assert not held, f"{info.name} holds module-level state: {held}"
