"""A depth camera whose depth reads a few percent long or short is measured against the table and undone."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from core.frames import RGBDFrame
from core.pointcloud import depth_to_points
from perception.depth_scale import correct_depth_scale, table_depth_scale, world_heights
from sim.synthetic import SyntheticObject, render_scene

TABLE_Z = 0.0  # the synthetic scenes' table top


def scene() -> RGBDFrame:
    objects = [
        SyntheticObject.on_table("box", (0.05, 0.02), (0.06, 0.06, 0.08), (200, 30, 30)),
        SyntheticObject.on_table("cylinder", (-0.1, 0.08), (0.05, 0.05, 0.12), (30, 30, 200)),
        SyntheticObject.on_table("sphere", (0.12, -0.08), (0.07, 0.07, 0.07), (30, 200, 30)),
    ]
    frame, _ = render_scene(objects)
    return frame


def scaled(frame: RGBDFrame, factor: float, seed: int = 0, noise_m: float = 0.0) -> RGBDFrame:
    rng = np.random.default_rng(seed)
    depth = frame.depth * np.float32(factor) + rng.normal(0.0, noise_m, frame.depth.shape).astype(np.float32)
    return replace(frame, depth=depth.astype(np.float32))


@pytest.mark.parametrize("factor", [0.93, 0.97, 1.02, 1.06])
def test_a_global_depth_scale_is_measured_and_undone(factor: float) -> None:
    clean = scene()
    noisy = scaled(clean, factor, noise_m=0.003)
    estimate = table_depth_scale(noisy, TABLE_Z)
    assert estimate is not None and abs(estimate - factor) < 0.002
    fixed, ratio = correct_depth_scale(noisy, TABLE_Z)
    assert ratio == estimate and fixed.meta["depth_scale"] == f"{ratio:.4f}"
    # the object's points come back to where they are: the box top within a few millimetres
    box = clean.segmentation == 0
    before, _ = depth_to_points(noisy)
    after, _ = depth_to_points(fixed)
    truth, _ = depth_to_points(clean)
    error_before = np.nanmedian(np.linalg.norm(before[box] - truth[box], axis=1))
    error_after = np.nanmedian(np.linalg.norm(after[box] - truth[box], axis=1))
    assert error_before > 0.015
    assert error_after < 0.004


def test_a_frame_without_scale_error_is_left_as_it_is() -> None:
    clean = scene()
    fixed, ratio = correct_depth_scale(clean, TABLE_Z)
    assert fixed is clean and ratio == 1.0


def test_no_table_in_view_gives_no_estimate() -> None:
    clean = scene()
    assert clean.segmentation is not None
    # the camera sees only the objects: the table is cut away
    depth = np.where(clean.segmentation >= 0, clean.depth, np.nan).astype(np.float32)
    frame = replace(clean, depth=depth)
    assert table_depth_scale(frame, TABLE_Z) is None
    assert correct_depth_scale(frame, TABLE_Z)[1] == 1.0
    # nor does a table height the camera is not above
    assert table_depth_scale(clean, float(clean.cam_to_world[2, 3]) + 0.5) is None


def test_world_heights_are_the_back_projections_z() -> None:
    frame = scaled(scene(), 1.03, noise_m=0.002)
    depth = frame.depth.copy()
    depth[:5, :7] = np.nan  # invalid pixels are left out, as depth_to_points leaves them out
    depth[10, 10] = 0.0
    frame = replace(frame, depth=depth)
    points, valid = depth_to_points(frame)
    heights = world_heights(frame)
    assert heights.shape == (int(valid.sum()),)
    assert np.allclose(heights, points[valid][:, 2], rtol=0.0, atol=1e-9)
