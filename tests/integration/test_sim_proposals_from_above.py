"""Proposals of the sim's objects seen by a sharp camera straight down: the margin band gives an object
back the bottom of its walls, never the table round its base (``ProposalConfig.grow_min_height``)."""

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
