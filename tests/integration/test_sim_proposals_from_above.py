"""Proposals of the sim's objects seen from above: by a sharp camera, the margin band gives an object
back the bottom of its walls, never the table round its base (``ProposalConfig.grow_min_height``); by a
coarse one, a duck or a teddy stays one proposal, its steep sides held together
(``ProposalConfig.sampled_slope_deg``)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from perception import ProposalConfig, propose_objects
from sim import SceneSpec, SimWorld
from sim.camera import CameraConfig, camera_at
from sim.cameras import looking_at
from sim.synthetic import mask_iou


def _best_matches(seed: int, num_objects: int, camera: CameraConfig, config: ProposalConfig,
                  min_pixels: int) -> dict[str, tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_] | None]]:
    """Per object of the sim scene ``seed`` that ``camera`` shows in at least ``min_pixels`` pixels: its
    ground-truth mask and the mask of the proposal that overlaps it best (None without proposals)."""
    world = SimWorld(SceneSpec(seed=seed, num_objects=num_objects))
    try:
        world.camera = camera
        frame = world.render()
        assert frame.segmentation is not None
        proposals = propose_objects(frame, config).proposals
        out: dict[str, tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_] | None]] = {}
        for o in world.objects:
            truth = frame.segmentation == o.object_id
            if truth.sum() >= min_pixels:
                best = max(proposals, key=lambda p: mask_iou(p.mask, truth), default=None)
                out[o.entry.name] = (truth, None if best is None else best.mask)
        return out
    finally:
        world.close()


SHARP_FROM_ABOVE = camera_at(CameraConfig(width=1280, height=960, fov_deg=50.0), looking_at((0.5, -0.03, 0.0), 1.0, 89.0, 0.0))
COARSE_FROM_ABOVE = camera_at(CameraConfig(width=464, height=261, fov_deg=75.0), looking_at((0.5, -0.03, 0.0), 1.1, 85.0, 0.0))
"""464x261 at 75 deg, 1.1 m away and 5 deg off straight down: about 6 mm a pixel, coarser than the voxel grid."""


def _table_shares(config: ProposalConfig) -> dict[str, float]:
    """Per object, the share of its best proposal that is not the object, over the object's own area."""
    matches = _best_matches(3002, 6, SHARP_FROM_ABOVE, config, min_pixels=50)
    return {name: float((best & ~truth).sum()) / float(truth.sum())
            for name, (truth, best) in matches.items() if best is not None}


def test_no_rim_of_table_joins_an_object_seen_from_above() -> None:
    shares = _table_shares(ProposalConfig())
    assert len(shares) >= 5
    assert max(shares.values()) < 0.01, shares
    # the floor is what keeps it out: band pixels on the table plane would join as a rim
    assert max(_table_shares(ProposalConfig(grow_min_height=-1.0)).values()) > 0.03


def _coarse_ious(seed: int, config: ProposalConfig) -> dict[str, float]:
    """Each object's best proposal IoU from :data:`COARSE_FROM_ABOVE`."""
    matches = _best_matches(seed, 7, COARSE_FROM_ABOVE, config, min_pixels=20)
    return {name: 0.0 if best is None else mask_iou(best, truth) for name, (truth, best) in matches.items()}


def test_a_coarse_camera_from_above_keeps_each_object_one_proposal() -> None:
    for seed in (3005, 3006):
        ious = _coarse_ious(seed, ProposalConfig())
        assert len(ious) >= 6 and min(ious.values()) >= 0.9, (seed, ious)
        # with the neighbourhood of a surface facing the camera, ducks and teddies part in two
        flat_only = _coarse_ious(seed, ProposalConfig(sampled_slope_deg=0.0))
        assert sum(v < 0.6 for v in flat_only.values()) >= 2, (seed, flat_only)
