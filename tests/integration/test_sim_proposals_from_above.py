"""Proposals of the sim's objects seen from above: by a sharp camera, the margin band gives an object
back the bottom of its walls, never the table round its base (``ProposalConfig.grow_min_height``); by a
coarse one, a duck or a teddy stays one proposal, its steep sides held together
(``ProposalConfig.sampled_slope_deg``)."""

from __future__ import annotations

from perception import ProposalConfig, propose_objects
from sim import SceneSpec, SimWorld
from sim.camera import CameraConfig, camera_at
from sim.cameras import looking_at
from sim.synthetic import mask_iou


def _table_shares(config: ProposalConfig) -> dict[str, float]:
    world = SimWorld(SceneSpec(seed=3002, num_objects=6))
    try:
        world.camera = camera_at(CameraConfig(width=1280, height=960, fov_deg=50.0),
                                 looking_at((0.5, -0.03, 0.0), 1.0, 89.0, 0.0))
        frame = world.render()
        assert frame.segmentation is not None
        proposals = propose_objects(frame, config).proposals
        shares = {}
        for o in world.objects:
            truth = frame.segmentation == o.object_id
            if truth.sum() < 50:
                continue
            best = max(proposals, key=lambda p: mask_iou(p.mask, truth))
            shares[o.entry.name] = float((best.mask & ~truth).sum()) / float(truth.sum())
        return shares
    finally:
        world.close()


def test_no_rim_of_table_joins_an_object_seen_from_above() -> None:
    shares = _table_shares(ProposalConfig())
    assert len(shares) >= 5
    assert max(shares.values()) < 0.01, shares
    # the floor is what keeps it out: band pixels on the table plane would join as a rim
    assert max(_table_shares(ProposalConfig(grow_min_height=-1.0)).values()) > 0.03


def _coarse_ious(seed: int, config: ProposalConfig) -> dict[str, float]:
    """Each object's best proposal IoU from a 464x261, 75 deg camera 1.1 m away, 5 deg off straight down
    (about 6 mm a pixel: coarser than the voxel grid)."""
    world = SimWorld(SceneSpec(seed=seed, num_objects=7))
    try:
        world.camera = camera_at(CameraConfig(width=464, height=261, fov_deg=75.0),
                                 looking_at((0.5, -0.03, 0.0), 1.1, 85.0, 0.0))
        frame = world.render()
        assert frame.segmentation is not None
        proposals = propose_objects(frame, config).proposals
        ious = {}
        for o in world.objects:
            truth = frame.segmentation == o.object_id
            if truth.sum() >= 20:
                ious[o.entry.name] = max((mask_iou(p.mask, truth) for p in proposals), default=0.0)
        return ious
    finally:
        world.close()


def test_a_coarse_camera_from_above_keeps_each_object_one_proposal() -> None:
    for seed in (3005, 3006):
        ious = _coarse_ious(seed, ProposalConfig())
        assert len(ious) >= 6 and min(ious.values()) >= 0.9, (seed, ious)
        # with the neighbourhood of a surface facing the camera, ducks and teddies part in two
        flat_only = _coarse_ious(seed, ProposalConfig(sampled_slope_deg=0.0))
        assert sum(v < 0.6 for v in flat_only.values()) >= 2, (seed, flat_only)
