"""Back-projection and geometric proposals on crafted (ray-cast numpy) RGB-D frames."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np
import pytest

from perception import ProposalConfig, RGBDFrame, depth_to_points, propose_objects
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import mask_iou, render_scene

SCENE = [
    Obj.on_table("box", (-0.15, 0.0), (0.05, 0.05, 0.05), (220, 30, 30), yaw=0.3),
    Obj.on_table("box", (0.0, 0.06), (0.04, 0.04, 0.04), (30, 40, 210)),
    Obj.on_table("cylinder", (0.15, 0.0), (0.05, 0.05, 0.10), (30, 180, 40)),
    Obj.on_table("sphere", (0.05, -0.12), (0.05, 0.05, 0.05), (230, 220, 40)),
    Obj.on_table("box", (-0.05, 0.16), (0.08, 0.02, 0.03), (120, 40, 160), yaw=0.7),
]


def _match(proposals, gt_masks):
    out = []
    for g in gt_masks:
        ious = [mask_iou(p.mask, g) for p in proposals]
        out.append(max(ious) if ious else 0.0)
    return out


def test_depth_to_points_recovers_table_plane_and_flags_invalid():
    frame, _ = render_scene([], width=160, height=120)
    depth = frame.depth.copy()
    depth[0, 0] = np.nan
    depth[0, 1] = 0.0
    depth[0, 2] = -1.0
    depth[0, 3] = np.inf
    frame = RGBDFrame(frame.rgb, depth, frame.intrinsics, frame.cam_to_world)
    pts, valid = depth_to_points(frame)
    assert pts.shape == (120, 160, 3) and pts.dtype == np.float64 and valid.shape == (120, 160)
    assert not valid[0, :4].any() and np.isnan(pts[0, :4]).all()
    table = valid & (np.abs(pts[..., 2]) < 0.1)
    assert table.sum() > 0.5 * valid.sum()
    np.testing.assert_allclose(pts[table][:, 2], 0.0, atol=1e-5)


def test_depth_to_points_matches_known_geometry():
    # Camera straight down from 1 m over the origin: the centre pixel maps to (0, 0, 0).
    from core.frames import CameraIntrinsics
    from sim.synthetic import look_at_cam_to_world

    intr = CameraIntrinsics(5, 5, 10.0, 10.0, 2.0, 2.0)
    c2w = look_at_cam_to_world((0, 0, 1.0), (0, 0, 0))
    frame = RGBDFrame(np.zeros((5, 5, 3), np.uint8), np.ones((5, 5), np.float32), intr, c2w)
    pts, valid = depth_to_points(frame)
    assert valid.all()
    np.testing.assert_allclose(pts[2, 2], [0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(pts[..., 2], 0.0, atol=1e-12)
    # pixel one step right -> 0.1 m along camera x (world x for this pose)
    np.testing.assert_allclose(np.abs(pts[2, 3] - pts[2, 2]).max(), 0.1, atol=1e-12)


def test_proposals_match_ground_truth_masks():
    frame, gt = render_scene(SCENE)
    pset = propose_objects(frame)
    assert len(pset.proposals) == len(SCENE)
    ious = _match(pset.proposals, gt)
    assert min(ious) > 0.85, ious
    plane = np.asarray(pset.table_plane)
    assert plane[2] > 0.99 and abs(plane[3]) < 2e-3  # z = 0 table, not the floor below
    for p in pset.proposals:
        x0, y0, x1, y1 = p.box_xyxy
        ys, xs = np.nonzero(p.mask)
        assert (x0, y0, x1, y1) == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
        assert len(p.points) == p.pixel_count == len(p.colors)
        assert p.colors.dtype == np.uint8
        np.testing.assert_allclose(p.rotation @ p.rotation.T, np.eye(3), atol=1e-9)
    # 3D boxes: the cylinder is 10 cm tall, 5 cm wide, centred on (0.15, 0)
    cyl = max(pset.proposals, key=lambda p: p.extents[2])
    np.testing.assert_allclose(cyl.center, [0.15, 0.0, 0.05], atol=0.006)
    np.testing.assert_allclose(sorted(cyl.extents), [0.05, 0.05, 0.1], atol=0.006)
    # display cloud: capped, segment ids consistent
    assert len(pset.scene_points) <= ProposalConfig().max_scene_points
    assert pset.scene_colors.dtype == np.uint8 and pset.scene_segment.dtype == np.int32
    assert set(np.unique(pset.scene_segment)) <= set(range(-1, len(SCENE)))
    assert (pset.scene_segment >= 0).any()


def test_empty_table_gives_no_proposals():
    frame, _ = render_scene([])
    pset = propose_objects(frame)
    assert pset.proposals == [] and pset.table_plane is not None


def test_all_nan_frame_gives_no_proposals():
    frame, _ = render_scene(SCENE, width=320, height=240)
    nan = RGBDFrame(frame.rgb, np.full_like(frame.depth, np.nan), frame.intrinsics, frame.cam_to_world)
    pset = propose_objects(nan)
    assert pset.proposals == [] and pset.table_plane is None and len(pset.scene_points) == 0


def test_nan_holes_and_noise_do_not_break_proposals():
    frame, gt = render_scene(SCENE, noise_std=0.0005)
    depth = frame.depth.copy()
    rng = np.random.default_rng(1)
    depth[rng.random(depth.shape) < 0.05] = np.nan
    depth[100:140, 200:260] = 0.0
    pset = propose_objects(RGBDFrame(frame.rgb, depth, frame.intrinsics, frame.cam_to_world))
    assert len(pset.proposals) == len(SCENE)
    assert min(_match(pset.proposals, gt)) > 0.7


def test_object_cut_by_image_border_is_still_proposed():
    # Camera looking at a point so that the box at x=0.3 runs off the right image edge.
    objs = [Obj.on_table("box", (0.39, 0.0), (0.06, 0.06, 0.05), (30, 40, 210))]
    frame, gt = render_scene(objs, eye=(0.0, -0.5, 0.5), target=(0.0, 0.0, 0.0), vertical_fov_deg=45)
    assert gt[0][:, -1].any(), "test scene must cut the object at the border"
    pset = propose_objects(frame)
    assert len(pset.proposals) == 1
    assert mask_iou(pset.proposals[0].mask, gt[0]) > 0.85
    assert pset.proposals[0].box_xyxy[2] == frame.rgb.shape[1]


@pytest.mark.parametrize("kwargs", [dict(max_scene_points=1000), dict(workspace_max=(1.0, 1.0, 0.5))])
def test_config_knobs(kwargs):
    frame, _ = render_scene(SCENE, width=320, height=240)
    pset = propose_objects(frame, ProposalConfig(**kwargs))
    assert len(pset.proposals) == len(SCENE)
    assert len(pset.scene_points) <= kwargs.get("max_scene_points", 60_000)


def test_fixture_boxes_are_masked_out():
    # A "fixture" (say the robot's base) stands on the table like an object; listed in
    # exclude_boxes, it must vanish from the proposals while the real objects stay.
    frame, gt = render_scene(SCENE)
    fixture = SCENE[2]  # the cylinder at (0.15, 0), 5 x 5 x 10 cm
    box = ((0.12, -0.03, -0.001), (0.18, 0.03, 0.11))
    pset = propose_objects(frame, ProposalConfig(exclude_boxes=(box,)))
    assert len(pset.proposals) == len(SCENE) - 1
    kept = _match(pset.proposals, [g for i, g in enumerate(gt) if i != 2])
    assert min(kept) > 0.85, kept
    assert all(np.linalg.norm(p.center[:2] - np.array([0.15, 0.0])) > 0.05 for p in pset.proposals)
    assert fixture.kind == "cylinder"


TOUCHING = {
    "two boxes side by side": [
        Obj.on_table("box", (0.0, 0.0), (0.05, 0.05, 0.05), (200, 30, 30)),
        Obj.on_table("box", (0.05, 0.0), (0.05, 0.05, 0.05), (30, 30, 200)),
    ],
    "cylinder behind a box": [
        Obj.on_table("box", (0.0, 0.0), (0.06, 0.06, 0.04), (200, 30, 30)),
        Obj.on_table("cylinder", (0.0, 0.055), (0.05, 0.05, 0.08), (30, 200, 30)),
    ],
    "three in a row": [
        Obj.on_table("box", (-0.05, 0.0), (0.05, 0.05, 0.05), (200, 30, 30)),
        Obj.on_table("sphere", (0.0, 0.0), (0.05, 0.05, 0.05), (30, 200, 30)),
        Obj.on_table("cylinder", (0.05, 0.0), (0.05, 0.05, 0.07), (30, 30, 200)),
    ],
    "ball against a flat box": [
        Obj.on_table("box", (0.0, 0.0), (0.08, 0.08, 0.03), (220, 200, 30)),
        Obj.on_table("sphere", (0.065, 0.0), (0.05, 0.05, 0.05), (30, 30, 200)),
    ],
    "white can against a green can": [
        Obj.on_table("cylinder", (0.12, -0.05), (0.06, 0.06, 0.05), (30, 180, 40)),
        Obj.on_table("cylinder", (0.12, 0.008), (0.05, 0.05, 0.09), (240, 240, 240)),
    ],
}


@pytest.mark.parametrize("name", sorted(TOUCHING))
def test_touching_objects_are_split(name):
    objs = TOUCHING[name]
    frame, gt = render_scene(objs)
    # they really touch: DBSCAN alone (no split) merges them into one cluster
    merged = propose_objects(frame, ProposalConfig(split_touching=False))
    assert len(merged.proposals) < len(objs)
    pset = propose_objects(frame)
    assert len(pset.proposals) == len(objs)
    ious = _match(pset.proposals, gt)
    assert min(ious) > 0.85, ious


def test_split_leaves_single_shaded_objects_whole():
    # Faces of one flat-coloured object differ in brightness only: no split inside an object.
    frame, gt = render_scene(SCENE, light_dir=(0.9, -0.1, 0.4))
    pset = propose_objects(frame)
    assert len(pset.proposals) == len(SCENE)
    assert min(_match(pset.proposals, gt)) > 0.85


def test_zero_and_inf_depth_are_invalid_not_objects():
    frame, _ = render_scene(SCENE, width=320, height=240)
    zero = RGBDFrame(frame.rgb, np.zeros_like(frame.depth), frame.intrinsics, frame.cam_to_world)
    assert propose_objects(zero).proposals == []
    depth = frame.depth.copy()
    depth[:, :40] = 0.0  # a dead sensor stripe
    depth[:20, :] = np.inf
    depth[200:, 100:140] = -1.0  # garbage
    pset = propose_objects(RGBDFrame(frame.rgb, depth, frame.intrinsics, frame.cam_to_world))
    assert all(np.isfinite(p.points).all() for p in pset.proposals)
    assert len(pset.proposals) == len(SCENE)
    assert np.isfinite(pset.scene_points).all()


def test_tiny_and_degenerate_frames_do_not_crash():
    frame, _ = render_scene(SCENE, width=8, height=6)
    propose_objects(frame)  # too few points for anything: no crash
    flat, _ = render_scene([], width=64, height=48, eye=(0.0, 0.0, 0.6))  # looking straight down
    assert propose_objects(flat).proposals == []


def test_objects_cut_by_top_and_left_borders():
    objs = [
        Obj.on_table("box", (-0.33, 0.0), (0.06, 0.06, 0.05), (30, 40, 210)),
        Obj.on_table("cylinder", (0.0, 0.3), (0.05, 0.05, 0.2), (200, 30, 30)),  # its top leaves the image
    ]
    frame, gt = render_scene(objs, eye=(0.0, -0.5, 0.5), target=(0.0, 0.0, 0.0), vertical_fov_deg=45)
    assert gt[0][:, 0].any() and gt[1][0, :].any(), "the scene must cut both objects at a border"
    pset = propose_objects(frame)
    assert len(pset.proposals) == 2
    assert min(_match(pset.proposals, gt)) > 0.85


def test_a_detached_fragment_of_the_same_colour_joins_its_object():
    body = Obj.on_table("cylinder", (0.0, 0.0), (0.07, 0.07, 0.09), (30, 160, 40))
    handle = Obj("box", (0.053, 0.0, 0.05), (0.008, 0.012, 0.04), (30, 160, 40))  # floats 1.4 cm off the side
    frame, gt = render_scene([body, handle])
    assert len(propose_objects(frame, ProposalConfig(merge_fragments=False)).proposals) == 2
    pset = propose_objects(frame)
    assert len(pset.proposals) == 1
    assert mask_iou(pset.proposals[0].mask, gt[0] | gt[1]) > 0.9
    # a small object of another colour, or one 3 cm away, stays its own proposal
    other = Obj("box", (0.053, 0.0, 0.05), (0.008, 0.012, 0.04), (200, 30, 200))
    assert len(propose_objects(render_scene([body, other])[0]).proposals) == 2
    far = Obj.on_table("box", (0.072, 0.0), (0.012, 0.012, 0.03), (30, 160, 40))
    assert len(propose_objects(render_scene([body, far])[0]).proposals) == 2


def test_a_sliver_joins_its_object_from_farther_than_a_fragment():
    """A mug's handle seen past its body: its roots hidden, what the camera sees of it is 2 cm off the
    body. A sliver that thin joins a body of its colour from there; a bigger part as far stays apart,
    and so does a sliver 3 cm off."""
    green = (30, 160, 40)
    body = Obj.on_table("cylinder", (0.0, 0.0), (0.07, 0.07, 0.09), green)
    sliver = Obj("box", (0.059, 0.0, 0.05), (0.008, 0.012, 0.04), green)  # 2 cm off the side
    frame, gt = render_scene([body, sliver])
    assert len(propose_objects(frame, ProposalConfig(merge_sliver_distance=0.015)).proposals) == 2
    joined = propose_objects(frame).proposals
    assert len(joined) == 1 and mask_iou(joined[0].mask, gt[0] | gt[1]) > 0.9
    bigger = render_scene([body, Obj.on_table("box", (0.068, 0.0), (0.024, 0.024, 0.05), green)])[0]  # as far
    assert len(propose_objects(bigger).proposals) == 2
    assert len(propose_objects(bigger, ProposalConfig(merge_sliver_fraction=1.0)).proposals) == 1, "within reach"
    farther = render_scene([body, Obj("box", (0.069, 0.0, 0.05), (0.008, 0.012, 0.04), green)])[0]  # 3 cm off
    assert len(propose_objects(farther).proposals) == 2
    assert len(propose_objects(farther, ProposalConfig(merge_sliver_distance=0.035)).proposals) == 1, "a sliver"


def test_a_part_over_its_bodys_footprint_joins_it_whatever_its_size():
    """A duck's head over its body: DBSCAN parts them where the neck hides, and the head is no small
    fragment. Two same-coloured objects side by side, as close, never share a footprint and stay two."""
    green = (30, 160, 40)
    body = Obj.on_table("box", (0.0, 0.0), (0.06, 0.05, 0.03), green)
    head = Obj("box", (0.012, 0.0, 0.063), (0.04, 0.04, 0.04), green)  # 1.3 cm over the body, as big
    frame, gt = render_scene([body, head])
    assert len(propose_objects(frame, ProposalConfig(merge_fragments=False)).proposals) == 2
    pset = propose_objects(frame)
    assert len(pset.proposals) == 1
    assert mask_iou(pset.proposals[0].mask, gt[0] | gt[1]) > 0.9
    beside, _ = render_scene([body, Obj.on_table("box", (0.068, 0.0), (0.05, 0.05, 0.03), green)])  # 1.3 cm apart
    assert len(propose_objects(beside, ProposalConfig(merge_max_fraction=1.0)).proposals) == 1, "within reach"
    assert len(propose_objects(beside).proposals) == 2
    other_colour = Obj("box", (0.012, 0.0, 0.063), (0.04, 0.04, 0.04), (200, 30, 200))
    assert len(propose_objects(render_scene([body, other_colour])[0]).proposals) == 2


RED = (200, 30, 30)


@pytest.mark.parametrize(
    "objs, config",
    [
        # two red boxes 6 mm apart, the right one taller: a depth jump between them, one colour
        ([Obj.on_table("box", (-0.028, 0.0), (0.05, 0.05, 0.05), RED), Obj.on_table("box", (0.028, 0.0), (0.05, 0.05, 0.08), RED)],
         ProposalConfig(split_same_colour=True)),
        # a red cube pushed against a taller red box behind it: no depth jump, a concave crease
        ([Obj.on_table("box", (0.0, -0.03), (0.05, 0.05, 0.05), RED), Obj.on_table("box", (0.0, 0.025), (0.06, 0.06, 0.09), RED)],
         ProposalConfig(split_same_colour=True, split_concave_deg=40.0)),
        ([Obj.on_table("box", (0.0, -0.03), (0.05, 0.05, 0.04), RED), Obj.on_table("cylinder", (0.0, 0.025), (0.06, 0.06, 0.10), RED)],
         ProposalConfig(split_same_colour=True, split_concave_deg=40.0)),
    ],
)
def test_touching_objects_of_one_colour_split_when_asked(objs, config):
    frame, masks = render_scene(objs)
    merged = propose_objects(frame).proposals  # the default: one colour, one proposal (catalog objects
    assert len(merged) == 1  # such as mugs and ducks split wrongly with these on; see ProposalConfig)
    split = propose_objects(frame, config).proposals
    assert len(split) == 2
    assert min(_match(split, masks)) > 0.9


def test_one_object_stays_whole_with_same_colour_splitting_on():
    objs = [Obj.on_table("cylinder", (0.0, 0.0), (0.07, 0.07, 0.08), RED), Obj.on_table("sphere", (0.12, 0.0), (0.05, 0.05, 0.05), RED)]
    frame, masks = render_scene(objs)
    props = propose_objects(frame, ProposalConfig(split_same_colour=True, split_concave_deg=40.0)).proposals
    assert len(props) == 2 and min(_match(props, masks)) > 0.9


def test_the_table_plane_is_the_same_every_call():
    # open3d shares a seeded RANSAC's draws among its threads in the order they run: on more than
    # one thread the same cloud and seed gave another set of inliers now and then
    from dataclasses import replace

    from perception.proposals import find_table_plane

    rng = np.random.default_rng(0)
    table = np.c_[rng.uniform(-0.3, 0.3, (20000, 2)), rng.normal(0.0, 0.002, 20000)]
    cloud = np.vstack([table, rng.uniform(-0.1, 0.1, (8000, 3)) + np.array([0.0, 0.0, 0.1])])
    config = replace(ProposalConfig(), plane_sample_points=len(cloud), plane_ransac_iterations=200,
                     plane_distance_threshold=0.004)
    planes = {tuple(find_table_plane(cloud, config) or ()) for _ in range(120)}
    assert len(planes) == 1
    (plane,) = planes
    assert abs(plane[2]) > 0.99 and abs(plane[3]) < 0.003  # the table, at z = 0


def test_fragments_within_reach_are_measured_exactly_not_on_a_sample():
    """``merge_distance`` is tested on the points themselves: a handle 1.4 cm off a large body joins it
    however many points the body has."""
    body = Obj.on_table("cylinder", (0.0, 0.0), (0.07, 0.07, 0.09), (30, 160, 40))
    handle = Obj("box", (0.053, 0.0, 0.05), (0.008, 0.012, 0.04), (30, 160, 40))
    for width, height in ((640, 480), (1280, 960)):
        frame, _ = render_scene([body, handle], width=width, height=height)
        assert len(propose_objects(frame).proposals) == 1, (width, height)


def _grid(x: tuple[float, float], y: tuple[float, float], z: float, step: float = 0.002) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(x[0], x[1], step), np.arange(y[0], y[1], step))
    return np.c_[xs.ravel(), ys.ravel(), np.full(xs.size, z)]


def test_a_part_over_another_joins_it_across_the_gap_a_camera_above_cannot_see():
    """Seen from above, a duck's neck is hidden under its head: the head's nearest visible points are
    more than ``merge_distance`` from the body's, though it is over the body's footprint, within reach
    on the table, and its heights meet the body's. A part hovering higher, or one beside, stays apart."""
    from scipy.spatial import KDTree

    from perception.proposals.merge import merge_fragments

    config = ProposalConfig()
    head_xy = ((0.0, 0.03), (-0.015, 0.015))
    body = np.vstack([_grid((-0.04, 0.04), (-0.03, 0.03), z) for z in (0.025, 0.035)])
    hidden = np.all((body[:, :2] > [-0.01, -0.025]) & (body[:, :2] < [0.04, 0.025]), axis=1)
    body = body[~hidden]  # the head hides the body's top beneath it and a margin round it
    head = np.vstack([_grid(*head_xy, z) for z in (0.047, 0.055, 0.063)])

    def merged(part: np.ndarray) -> bool:
        pts = np.vstack([body, part])
        cols = np.full((len(pts), 3), (200, 40, 40), np.uint8)
        labels = np.r_[np.zeros(len(body), np.int64), np.ones(len(part), np.int64)]
        merge_fragments(pts, cols, labels, config)
        return len(np.unique(labels)) == 1

    nearest = KDTree(body).query(head, k=1)[0].min()
    assert nearest > config.merge_distance  # measured in 3D, the head is out of reach
    assert merged(head)
    assert not merged(head + np.array([0.0, 0.0, 0.05]))  # hovering over the body (a link of the arm): apart
    beside = head + np.array([0.045, 0.0, 0.0])
    assert KDTree(body[:, :2]).query(beside[:, :2], k=1)[0].min() <= config.merge_distance
    assert not merged(beside)  # within reach on the table but beside the footprint: two objects
