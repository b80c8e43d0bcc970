"""Proposals in metres whatever the camera (``perception.proposals.scale``): the same crafted scene gives
the same objects at 320x240, 640x480 and 1280x960; a pixel's footprint sums to the area it sees; a camera
that samples coarser than the voxel grid gets its clustering scaled, a finer one the config unchanged."""

from __future__ import annotations

import numpy as np
import pytest

from perception.proposals import ProposalConfig, propose_objects
from perception.proposals.scale import covers_min_area, for_sampling, min_pixels, pixel_areas
from sim.synthetic import SyntheticObject as S
from sim.synthetic import mask_iou, render_scene

SCENE = [
    S.on_table("box", (-0.12, 0.0), (0.05, 0.05, 0.05), (200, 30, 30)),
    S.on_table("cylinder", (0.12, 0.05), (0.05, 0.05, 0.09), (30, 200, 30)),
    S.on_table("box", (0.0, -0.08), (0.016, 0.016, 0.016), (30, 30, 220)),   # small: ~40 px at 320x240
    S.on_table("box", (0.02, 0.12), (0.018, 0.018, 0.012), (220, 200, 30)),  # small and flat
    S.on_table("box", (-0.05, 0.16), (0.009, 0.009, 0.004), (200, 60, 200)),  # a speck, under 1.6 cm^2
]
RESOLUTIONS = ((320, 240), (640, 480), (1280, 960))


def _found(frame, masks, config=None) -> list[bool]:
    props = propose_objects(frame, config).proposals
    return [max((mask_iou(p.mask, m) for p in props), default=0.0) >= 0.5 for m in masks]


def test_the_same_objects_are_proposed_at_every_resolution() -> None:
    found = {}
    for w, h in RESOLUTIONS:
        frame, masks = render_scene(SCENE, width=w, height=h)
        found[w] = _found(frame, masks)
    assert found[320] == found[640] == found[1280]
    assert found[640][:4] == [True] * 4  # every real object, the small ones included
    assert not found[640][4]  # the speck covers less than min_object_area at any resolution


def test_a_pixel_count_would_keep_different_objects_per_resolution() -> None:
    # what the metric rule replaces: 40 pixels drops the small cube at 320x240 but keeps the speck at 1280x960
    pixels_only = ProposalConfig(min_object_area=0.0, min_object_pixels=40)
    low, high = (render_scene(SCENE, width=w, height=h) for w, h in (RESOLUTIONS[0], RESOLUTIONS[2]))
    assert _found(*low, pixels_only) != _found(*high, pixels_only)


def test_pixel_footprints_sum_to_the_area_seen() -> None:
    # a plane 2 m away facing the camera, 60 deg vertical fov at 4:3: the image sees (2 tan 30)^2 * 4/3 m^2
    fov, z, (w, h) = 60.0, 2.0, (160, 120)
    fy = (h / 2) / np.tan(np.radians(fov / 2))
    areas = pixel_areas(np.full((h, w), z), fy, fy)
    assert areas.sum() == pytest.approx((2 * z * np.tan(np.radians(fov / 2))) ** 2 * w / h)


def test_min_area_in_pixels_follows_depth_and_focal_length() -> None:
    cfg = ProposalConfig()
    near, far = pixel_areas(np.full(10, 0.5), 500.0, 500.0), pixel_areas(np.full(10, 1.0), 500.0, 500.0)
    assert min_pixels(near, cfg) == pytest.approx(4 * min_pixels(far, cfg), rel=0.05)  # near pixels are smaller
    assert min_pixels(near, ProposalConfig(min_object_area=0.0)) == cfg.min_object_pixels
    assert covers_min_area(pixel_areas(np.full(50, 1.0), 500.0, 500.0), cfg)  # 2 cm^2
    assert not covers_min_area(pixel_areas(np.full(30, 1.0), 500.0, 500.0), cfg)  # 1.2 cm^2


def test_clustering_scales_only_for_a_coarse_camera() -> None:
    cfg = ProposalConfig()
    assert cfg.sampled_slope_deg == pytest.approx(60.0)  # the numbers below: a 60 deg slope doubles the step
    assert for_sampling(cfg, np.full(100, 1.0), 461.0, 461.0) is cfg  # the default camera: 2.2 mm pixels
    coarse = for_sampling(cfg, np.full(100, 1.5), 150.0, 156.0)  # 1 cm pixels: twice the voxel
    assert coarse.voxel_size == pytest.approx(0.01) and coarse.dbscan_eps == pytest.approx(4 * cfg.dbscan_eps)
    assert coarse.assign_max_distance == pytest.approx(2 * cfg.assign_max_distance)
    assert coarse.min_object_points == int(np.ceil(cfg.min_object_points / 4))
    assert for_sampling(cfg, np.array([np.nan]), 150.0, 150.0) is cfg


def test_pixels_finer_than_a_voxel_but_not_on_a_steep_side_widen_the_neighbourhood_only() -> None:
    cfg = ProposalConfig()
    between = for_sampling(cfg, np.full(100, 1.2), 300.0, 300.0)  # 4 mm pixels: 8 mm apart up a 60 deg side
    assert between.dbscan_eps == pytest.approx(1.6 * cfg.dbscan_eps)
    assert between.voxel_size == cfg.voxel_size and between.min_object_points == cfg.min_object_points
    assert between.assign_max_distance == cfg.assign_max_distance
    assert for_sampling(ProposalConfig(sampled_slope_deg=0.0), np.full(100, 1.2), 300.0, 300.0).dbscan_eps == cfg.dbscan_eps


def test_a_coarse_camera_still_delineates_the_objects() -> None:
    objects = [*SCENE[:2], S.on_table("box", (0.0, -0.08), (0.03, 0.03, 0.03), (30, 30, 220))]
    frame, masks = render_scene(objects, width=320, height=240, vertical_fov_deg=60.0, eye=(0.0, -0.5, 1.1),
                                table_half_extent=1.5)
    props = propose_objects(frame).proposals
    ious = [max((mask_iou(p.mask, m) for p in props), default=0.0) for m in masks]
    assert min(ious) >= 0.8, ious
