"""Each grasp check and score part on crafted clouds: normals, antipodal, width (too wide, a mug's
rim), contact depth, clearance against the scene and the table, approach, balance, reach, workspace;
the rescore path and its speed."""

from __future__ import annotations

import time

import numpy as np
import pytest

from core.geometry import pose_matrix, rotation_about_z
from manipulation import GraspPlanner, GraspPlannerConfig, PandaGripper, plan_grasps, rescore
from manipulation.grasps import SCORE_PARTS, estimate_normals
from tests.support.clouds import box_surface, table_points

DOWN = np.diag([1.0, -1.0, -1.0])  # gripper frame pointing down, closing along world -y


def top_pose(xy, z, yaw=0.0) -> np.ndarray:
    return pose_matrix([xy[0], xy[1], z], rotation_about_z(yaw) @ DOWN)


def visible_from(points: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Keep the box-surface points whose face looks toward ``eye`` (a crude single-view render)."""
    c = points.mean(axis=0)
    d = points - c
    half = np.abs(d).max(axis=0)
    keep = np.zeros(len(points), dtype=bool)
    for axis in range(3):
        for sign in (-1, 1):
            on_face = np.isclose(d[:, axis], sign * half[axis], atol=1e-6)
            normal = np.zeros(3)
            normal[axis] = sign
            if normal @ (eye - c) > 0:
                keep |= on_face
    return points[keep]


def cylinder_surface(center, radius, height, spacing=0.003, hollow=False, wall=0.004):
    """Side (and top/bottom disc, or an open top with an inner wall when hollow) of a z-cylinder."""
    cx, cy, z0 = center
    n = max(12, int(2 * np.pi * radius / spacing))
    th = np.linspace(0, 2 * np.pi, n, endpoint=False)
    zs = np.arange(z0, z0 + height + 1e-9, spacing)
    tt, zz = np.meshgrid(th, zs)
    side = np.c_[cx + radius * np.cos(tt.ravel()), cy + radius * np.sin(tt.ravel()), zz.ravel()]
    parts = [side]
    if hollow:
        r_in = radius - wall
        inner = np.c_[cx + r_in * np.cos(tt.ravel()), cy + r_in * np.sin(tt.ravel()), zz.ravel()]
        parts.append(inner)
        ring_r = np.linspace(r_in, radius, 3)
        rr, t2 = np.meshgrid(ring_r, th)
        parts.append(np.c_[cx + rr.ravel() * np.cos(t2.ravel()), cy + rr.ravel() * np.sin(t2.ravel()),
                           np.full(rr.size, z0 + height)])
    else:
        rr = np.arange(0, radius, spacing)
        for z in (z0, z0 + height):
            for r in rr:
                m = max(6, int(2 * np.pi * r / spacing))
                a = np.linspace(0, 2 * np.pi, m, endpoint=False)
                parts.append(np.c_[cx + r * np.cos(a), cy + r * np.sin(a), np.full(m, z)])
    return np.vstack(parts)


# ------------------------------------------------------------------------------ gripper model
def test_gripper_model_dimensions_and_pads():
    g = PandaGripper()
    assert g.max_width == pytest.approx(0.08)
    lo, hi = g.pad_z_range()
    assert hi == pytest.approx(g.tip_offset) and hi - lo == pytest.approx(g.finger_depth)
    boxes = g.local_boxes(0.08)
    # fingers sit just outside the opening; the palm starts where the pads end
    (cl, el), (cr, er), (cp, ep) = boxes
    assert cl[1] + el[1] / 2 == pytest.approx(-0.04) and cr[1] - er[1] / 2 == pytest.approx(0.04)
    assert cp[2] + ep[2] / 2 == pytest.approx(lo)
    assert g.clamp_width(0.2) == pytest.approx(0.08) and g.clamp_width(-1) == 0.0
    # every box lies inside the bounding radius, sweep included
    r = g.bounding_radius(0.08, 0.1)
    for c, e in g.local_boxes(0.08, 0.1):
        assert np.linalg.norm(np.abs(c) + e / 2) <= r + 1e-12


def test_lowest_corner_z_is_the_lowest_box_corner():
    from manipulation.gripper import box_corners, lowest_corner_z

    g = PandaGripper()
    boxes = g.local_boxes(0.06, 0.1)
    centres, halves = np.stack([c for c, _ in boxes]), np.stack([e for _, e in boxes]) / 2.0
    poses = [pose_matrix([0.4, 0.1, 0.2], rotation_about_z(yaw) @ DOWN @ rotation_about_z(0.3 * yaw))
             for yaw in (0.0, 0.7, 2.0)]
    poses.append(pose_matrix([0.4, 0.1, 0.2], np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])))
    expected = [[float(box_corners(*box)[:, 2].min()) for box in g.finger_boxes(pose, 0.06, 0.1)] for pose in poses]
    for pose, want in zip(poses, expected, strict=True):
        np.testing.assert_allclose(lowest_corner_z(pose, centres, halves), want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lowest_corner_z(np.stack(poses), centres, halves), expected, rtol=0, atol=1e-12)


def test_batched_pad_ranges_match_between_pads():
    from manipulation.grasps.checks import between_pads, pads_y_range

    g = PandaGripper()
    rng = np.random.default_rng(11)
    # stretches of material along the closing axis with gaps either side of wall_gap, some outside
    # the open gripper, one cloud with nothing in the pad slab
    clouds = []
    for _ in range(40):
        ys = np.concatenate([rng.uniform(a, a + rng.uniform(0.002, 0.03), 30) for a in rng.uniform(-0.09, 0.06, 3)])
        clouds.append(np.c_[rng.uniform(-0.012, 0.012, len(ys)), ys, rng.uniform(-0.04, 0.012, len(ys))])
    clouds.append(np.c_[np.full(90, 0.5), np.zeros(90), np.zeros(90)])
    lo, hi = pads_y_range(np.stack(clouds), g, wall_gap=0.008)
    for cloud, low, high in zip(clouds, lo, hi, strict=True):
        pads = cloud[between_pads(cloud, g, 0.008)]
        if len(pads):
            assert (low, high) == (pads[:, 1].min(), pads[:, 1].max())
        else:
            assert (low, high) == (np.inf, -np.inf)
    assert np.isfinite(lo).sum() > 30


# ------------------------------------------------------------------------------ normals
def test_normals_of_a_box_face_outward_or_toward_the_camera():
    cfg = GraspPlannerConfig()
    cube = box_surface([0.5, 0.0, 0.025], 0.05)
    pts, normals = estimate_normals(cube, cfg)
    assert len(pts) < len(cube)  # voxelised
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    face = np.abs(pts[:, 0] - 0.525) < 1e-3  # the +x face, away from its edges
    face &= (np.abs(pts[:, 1]) < 0.015) & (np.abs(pts[:, 2] - 0.025) < 0.015)
    assert face.sum() > 10
    assert np.all(normals[face, 0] > 0.95)  # outward
    eye = np.array([0.5, 0.0, 1.0])  # camera straight above: the top face normals face it
    pts, normals = estimate_normals(cube, cfg, viewpoint=eye)
    top = (np.abs(pts[:, 2] - 0.05) < 1e-3) & (np.abs(pts[:, 0] - 0.5) < 0.015) & (np.abs(pts[:, 1]) < 0.015)
    assert np.all(normals[top, 2] > 0.95)


# ------------------------------------------------------------------------------ antipodal
def test_antipodal_aligned_beats_skewed_even_in_a_single_view():
    cube = box_surface([0.5, 0.0, 0.025], 0.05)
    eye = np.array([1.0, 0.3, 0.9])
    partial = visible_from(cube, eye)  # top, +x and +y faces only
    assert len(partial) < 0.6 * len(cube)
    aligned = rescore(top_pose([0.5, 0.0], 0.03, 0.0), partial, None, 0.0, viewpoint=eye)
    skewed = rescore(top_pose([0.5, 0.0], 0.03, np.deg2rad(35)), partial, None, 0.0, viewpoint=eye)
    assert aligned.valid and skewed.valid
    # the hidden -y face is left out, not counted as a bad contact
    assert aligned.score_parts["antipodal"] > 0.85
    assert skewed.score_parts["antipodal"] < aligned.score_parts["antipodal"] - 0.2
    assert skewed.score < aligned.score


def test_antipodal_candidates_follow_the_faces_of_a_rotated_box():
    box = box_surface([0.0, 0.0, 0.03], [0.04, 0.09, 0.06]) @ rotation_about_z(np.deg2rad(20)).T
    box += np.array([0.5, 0.0, 0.0])
    grasps = plan_grasps(box, None, 0.0, config=GraspPlannerConfig(n_top_yaws=0, n_side_directions=0))
    assert grasps, "no antipodal candidates"
    narrow = rotation_about_z(np.deg2rad(20))[:, 0]
    best = grasps[0]
    assert best.valid and abs(best.pose[:3, 1] @ narrow) > 0.99
    assert best.width == pytest.approx(0.05, abs=0.004)


# ------------------------------------------------------------------------------ width
def test_too_wide_cylinder_refused_with_the_width_reason():
    drum = cylinder_surface((0.5, 0.0, 0.0), 0.06, 0.08)  # 12 cm across
    grasps = plan_grasps(drum, table_points(), 0.0)
    assert grasps and not any(g.valid for g in grasps)
    assert all("gripper opens 8.0 cm" in str(g.refusal) for g in grasps), [g.refusal for g in grasps][:3]
    assert all(g.score_parts["width_fit"] == 0.0 for g in grasps)


def test_wide_mug_taken_by_its_rim_not_across_the_body():
    mug = cylinder_surface((0.5, 0.0, 0.0), 0.05, 0.09, hollow=True)  # 10 cm body, 4 mm wall
    grasps = plan_grasps(mug, table_points(), 0.0)
    valid = [g for g in grasps if g.valid]
    assert valid, "the rim should be graspable"
    best = valid[0]
    assert best.approach == "top"
    assert best.width < 0.04  # across the wall, not the 10 cm body
    r = np.linalg.norm(best.position[:2] - [0.5, 0.0])
    assert 0.04 < r < 0.06  # on the wall
    # grasps centred on the body straddle the hollow: the fingers land on the walls
    centred = [g for g in grasps if np.linalg.norm(g.position[:2] - [0.5, 0.0]) < 0.01]
    assert centred and not any(g.valid for g in centred)
    assert all("collides with the target" in str(g.refusal) or "misses" in str(g.refusal) for g in centred)


# ------------------------------------------------------------------------------ contact depth, table
def test_contact_depth_full_on_tall_partial_on_flat():
    tall = plan_grasps(box_surface([0.5, 0, 0.04], [0.04, 0.04, 0.08]), None, 0.0)[0]
    flat = plan_grasps(box_surface([0.5, 0, 0.006], [0.05, 0.03, 0.012]), None, 0.0)[0]
    assert tall.score_parts["contact_depth"] > 0.95
    assert 0.0 < flat.score_parts["contact_depth"] < 0.5
    # the fingertips stay above the table (tip_offset past the pose origin)
    g = PandaGripper()
    assert flat.position[2] + g.tip_offset >= GraspPlannerConfig().tip_table_clearance - 1e-9


def test_pose_into_the_table_refused():
    cube = box_surface([0.5, 0, 0.025], 0.05)
    low = rescore(top_pose([0.5, 0.0], -0.005), cube, None, 0.0)
    assert not low.valid and "hits the table" in str(low.refusal)
    assert low.score_parts["clearance"] == 0.0


# ------------------------------------------------------------------------------ clearance
def test_clearance_against_the_whole_scene_not_only_the_target():
    cube = box_surface([0.5, 0, 0.025], 0.05)
    pose = top_pose([0.5, 0.0], 0.03)  # closing along y
    alone = rescore(pose, cube, table_points(), 0.0)
    # a neighbour 1.5 cm beyond where the open finger goes (y = 0.04 .. 0.052)
    neighbour = box_surface([0.5, 0.09, 0.03], [0.04, 0.04, 0.06])
    near = rescore(pose, cube, np.vstack([table_points(), neighbour]), 0.0)
    blocking = box_surface([0.5, 0.06, 0.03], [0.04, 0.02, 0.06])
    blocked = rescore(pose, cube, np.vstack([table_points(), blocking]), 0.0)
    assert alone.valid and alone.score_parts["clearance"] == 1.0  # table points are the table check's
    assert near.valid and 0.0 < near.score_parts["clearance"] < 1.0
    assert not blocked.valid and "collides with another object" in str(blocked.refusal)


# ------------------------------------------------------------------------------ approach, balance
def test_approach_and_balance_parts():
    bar = box_surface([0.5, 0, 0.025], [0.03, 0.12, 0.05])
    centred = rescore(top_pose([0.5, 0.0], 0.03, np.pi / 2), bar, None, 0.0)  # closing along x
    off = rescore(top_pose([0.5, 0.045], 0.03, np.pi / 2), bar, None, 0.0)  # 4.5 cm along the bar
    assert centred.valid and off.valid
    assert centred.score_parts["balance"] == pytest.approx(1.0, abs=0.02)
    assert off.score_parts["balance"] < 0.3
    side = [g for g in plan_grasps(bar, None, 0.0) if g.approach == "side"]
    assert side and all(g.score_parts["approach"] == pytest.approx(GraspPlannerConfig().side_approach_score)
                        for g in side if abs(g.pose[2, 2]) < 1e-9)
    assert centred.score_parts["approach"] == 1.0


# ------------------------------------------------------------------------------ reach, workspace
def test_unreachable_object_refused_by_reach_and_workspace():
    far = box_surface([0.95, 0.0, 0.025], 0.05)
    grasps = plan_grasps(far, None, 0.0, config=GraspPlannerConfig(workspace_max=(0.9, 1.0, 1.5)))
    assert grasps and all("outside the workspace" in str(g.refusal) for g in grasps)

    def reach(pose):
        d = np.linalg.norm(pose[:2, 3])
        return (bool(d < 0.85), f"IK does not converge {d - 0.85:.2f} m beyond reach")

    grasps = plan_grasps(far, None, 0.0, reachability=reach)
    assert grasps and not any(g.valid for g in grasps)
    assert any("beyond reach" in str(g.refusal) for g in grasps)


def test_score_is_the_weighted_mean_of_the_parts():
    cube = box_surface([0.5, 0, 0.025], 0.05)
    cfg = GraspPlannerConfig()
    for g in plan_grasps(cube, None, 0.0, config=cfg)[:10]:
        assert set(g.score_parts) == set(SCORE_PARTS)
        w = cfg.weights
        expected = sum(w[k] * v for k, v in g.score_parts.items()) / sum(w[k] for k in g.score_parts)
        assert g.score == pytest.approx(expected)


# ------------------------------------------------------------------------------ rescore
def test_rescore_matches_plan_and_runs_while_dragging():
    rng = np.random.default_rng(0)
    cube = box_surface([0.5, 0, 0.025], 0.05, spacing=0.0015)
    scene = np.vstack([table_points(half=0.5, spacing=0.004), rng.uniform([0.2, -0.3, 0], [0.8, 0.3, 0.1], (5000, 3))])
    scene = scene[np.linalg.norm(scene[:, :2] - [0.5, 0.0], axis=1) > 0.16]
    assert len(scene) > 55000

    calls = []

    def reach(pose):
        calls.append(1)
        return True, "reachable"

    planner = GraspPlanner()
    grasps = planner.plan(cube, scene, 0.0, reachability=reach)
    best = grasps[0]
    again = planner.rescore(best.pose, cube, scene, 0.0, reachability=reach)
    assert again.score == pytest.approx(best.score) and again.refusal == best.refusal
    assert planner.cached_contexts == 1  # the plan's context, reused
    times = []
    for i in range(15):
        pose = best.pose.copy()
        pose[:3, 3] += [0.002 * np.sin(i), 0.002 * np.cos(i), 0.0]
        t0 = time.perf_counter()
        moved = planner.rescore(pose, cube, scene, 0.0, reachability=reach)
        times.append(time.perf_counter() - t0)
        assert moved.valid
    assert np.median(times) < 0.050, f"rescore median {np.median(times) * 1000:.1f} ms"
    # a new object cloud is a new context, not the cached one
    other = box_surface([0.5, 0, 0.02], [0.03, 0.03, 0.04])
    moved = planner.rescore(best.pose, other, scene, 0.0)
    assert moved.width < best.width and planner.cached_contexts == 2
