"""Proposals on noisy depth (crafted ray-cast scenes): the clutter protocol's dex noise, a depth scale
error (undone on the frame first, as the pipeline does) and a structured-light sensor's dropouts and
flying pixels (``sim.noise``)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from perception import ProposalConfig, propose_objects
from perception.depth_scale import correct_depth_scale
from perception.proposals import flying_pixels, has_dropouts, table_noise_sigma
from sim.noise import DexNoise, apply_dex, apply_sensor, noise_rng
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import mask_iou, render_scene

SCENE = [
    Obj.on_table("box", (-0.15, 0.0), (0.05, 0.05, 0.05), (220, 30, 30), yaw=0.3),
    Obj.on_table("box", (0.0, 0.06), (0.04, 0.04, 0.04), (30, 40, 210)),
    Obj.on_table("cylinder", (0.15, 0.0), (0.05, 0.05, 0.10), (30, 180, 40)),
    Obj.on_table("sphere", (0.05, -0.12), (0.05, 0.05, 0.05), (230, 220, 40)),
    Obj.on_table("box", (-0.05, 0.16), (0.08, 0.02, 0.03), (120, 40, 160), yaw=0.7),
    Obj.on_table("box", (-0.12, -0.12), (0.05, 0.025, 0.01), (240, 240, 240), yaw=-0.4),  # a domino: 1 cm thin
]
CONFIG = ProposalConfig()
TABLE_Z = 0.0  # the synthetic table top


def _observed(frame):
    """The frame as the pipeline hands it to perception: its depth scale checked against the table."""
    return correct_depth_scale(frame, TABLE_Z)[0]


@pytest.fixture(scope="module")
def scene():
    frame, masks = render_scene(SCENE)
    return frame, masks, propose_objects(frame, CONFIG)


def _best(props, mask):
    return max(props, key=lambda p: mask_iou(p.mask, mask))


def _dex(frame, seed):
    """The protocol's noise with its Gaussian field forced on (it is drawn in half the frames)."""
    depth, gamma, field = apply_dex(frame.depth, noise_rng(seed, 1), DexNoise(field_rate=1.0))
    assert field is not None
    return replace(frame, depth=depth), gamma


def test_a_noise_free_frame_takes_the_noise_free_path(scene):
    frame, masks, clean = scene
    assert clean.noise_sigma < CONFIG.noise_floor
    plain = propose_objects(frame, ProposalConfig(noise_adaptive=False))
    assert len(plain.proposals) == len(clean.proposals) == len(SCENE)
    for a, b in zip(plain.proposals, clean.proposals, strict=True):
        assert (a.mask == b.mask).all() and np.allclose(a.extents, b.extents)
    assert min(mask_iou(_best(clean.proposals, m).mask, m) for m in masks) > 0.9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dex_noise_keeps_masks_tight_and_adds_no_proposal(scene, seed):
    frame, masks, clean = scene
    noisy, gamma = _dex(frame, seed)
    observed, ratio = correct_depth_scale(noisy, TABLE_Z)
    assert abs(ratio - gamma) < 0.003  # the Gamma factor, measured on the table (1.0 when within tolerance)
    pset = propose_objects(observed, CONFIG)
    assert pset.noise_sigma > CONFIG.noise_floor  # measured on the table: about 3 mm here
    assert len(pset.proposals) == len(SCENE)  # no bump of the noise field became an object
    ious = [mask_iou(_best(pset.proposals, m).mask, m) for m in masks]
    assert min(ious) > 0.8 and float(np.median(ious)) > 0.9, ious  # the domino included
    # the 3D boxes stay those of the noise-free frame (the embedded model reads their extents)
    for m in masks:
        diff = np.abs(_best(pset.proposals, m).extents - _best(clean.proposals, m).extents)
        assert diff.max() < 0.01, diff
    # without the noise-aware steps the same frame is full of table bumps
    assert len(propose_objects(observed, replace(CONFIG, noise_adaptive=False)).proposals) > len(SCENE) + 10


def test_a_depth_scale_error_is_measured_on_the_table_and_undone(scene):
    frame, masks, clean = scene
    scaled = replace(frame, depth=(frame.depth * np.float32(1.03)).astype(np.float32))
    observed, ratio = correct_depth_scale(scaled, TABLE_Z)
    assert ratio == pytest.approx(1.03, abs=1e-3)
    fixed = propose_objects(observed, CONFIG)
    assert fixed.table_plane is not None and abs(fixed.table_plane[3]) < 0.002  # back at z = 0
    for m in masks:
        assert np.linalg.norm(_best(fixed.proposals, m).center - _best(clean.proposals, m).center) < 0.004
    # uncorrected, the cloud stays scaled about the camera: 1-2 cm off
    moved = propose_objects(scaled, CONFIG)
    off = [np.linalg.norm(_best(moved.proposals, m).center - _best(clean.proposals, m).center) for m in masks]
    assert max(off) > 0.01
    # a fixture box around one object keeps covering it once the scale is undone
    target = _best(clean.proposals, masks[2])
    lo, hi = target.center - target.extents / 2 - 0.01, target.center + target.extents / 2 + 0.01
    box = (tuple(float(v) for v in lo), tuple(float(v) for v in hi))
    masked = propose_objects(observed, replace(CONFIG, exclude_boxes=(box,)))
    assert max(mask_iou(p.mask, masks[2]) for p in masked.proposals) < 0.1
    assert len(masked.proposals) == len(SCENE) - 1


@pytest.mark.parametrize("seed", [0, 2])
def test_sensor_dropouts_and_flying_pixels(scene, seed):
    frame, masks, clean = scene
    depth, draw = apply_sensor(frame.depth, noise_rng(seed, 1), frame.intrinsics.fx)
    assert draw.flying_pixels > 100 and draw.dropped_pixels > 1000
    noisy = replace(frame, depth=depth)
    assert has_dropouts(noisy.depth) and not has_dropouts(frame.depth)
    pset = propose_objects(_observed(noisy), CONFIG)
    assert len(pset.proposals) == len(SCENE)
    ious = [mask_iou(_best(pset.proposals, m).mask, m) for m in masks]
    assert min(ious) > 0.75 and float(np.median(ious)) > 0.85, ious
    for m in masks:  # flying pixels dropped: no box stretched towards the table behind it
        grown = _best(pset.proposals, m).extents - _best(clean.proposals, m).extents
        assert grown.max() < 0.016, grown


def test_flying_pixels_are_mixed_returns_not_slopes():
    depth = np.ones((20, 20), np.float32)
    depth[:, 10:] = 1.2  # a 20 cm step
    depth[5, 10] = 1.1  # a mixed return on it
    ramp = np.tile(np.linspace(1.0, 1.3, 20, dtype=np.float32), (20, 1))  # a steep slope, 1.6 cm a pixel
    fly = flying_pixels(depth, 0.01)
    assert fly[5, 10] and fly.sum() <= 3
    assert not flying_pixels(ramp, 0.01)[1:-1, 1:-1].any()


def test_noise_helpers():
    rng = np.random.default_rng(0)
    heights = np.concatenate([rng.normal(0.0, 0.003, 50_000), rng.uniform(0.03, 0.1, 5000)])
    assert table_noise_sigma(heights) == pytest.approx(0.003, rel=0.05)  # objects do not count
    assert table_noise_sigma(np.zeros(10)) == 0.0
