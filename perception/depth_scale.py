"""Depth scale against a known plane: undo a depth camera's global scale error using the table.

A depth camera's scale drifts (temperature, an old calibration), and the clutter-removal protocol's
``dex`` noise draws one multiplicative factor per image: every reading is off by the same ratio, so
the whole cloud is stretched about the camera centre and a grasp planned on it lands centimetres from
the object. A stretch about the camera maps the table plane to a parallel plane, so with the table's
true height known (the work cell knows it), the height at which the camera sees the table gives the
ratio, and dividing the depth by it undoes the stretch. Local noise (the protocol's Gaussian field, a
sensor's edge artefacts) is left alone: it has no single cause to undo.

Pure numpy over :class:`core.frames.RGBDFrame`; the pipeline applies it to every frame it observes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from core.frames import RGBDFrame
from core.pointcloud import valid_depth_mask


@dataclass(frozen=True)
class DepthScaleConfig:
    """How the table is found and when a correction is worth making.

    search_m: how far (world z) from the true table height the observed table may be; a few times the
    largest scale error expected, times the camera's height above the table. bin_m: the histogram bin
    the table's height is found in. band_m: points within this of that bin make the table estimate.
    min_fraction: the table must cover at least this fraction of the image, else no estimate (a few
    objects' tops near the table's height are not a table).
    tolerance: ratios closer to 1 than this are left alone (below what the estimate can resolve).
    """

    search_m: float = 0.15
    bin_m: float = 0.002
    band_m: float = 0.01
    min_fraction: float = 0.2
    tolerance: float = 0.002


DEFAULT_DEPTH_SCALE = DepthScaleConfig()


def world_heights(frame: RGBDFrame) -> np.ndarray:
    """World z of every valid pixel (row-major), as :func:`core.pointcloud.depth_to_points` gives it,
    without back-projecting x and y: z_world = depth * (the pixel ray's world-z component) + camera z,
    one multiply per pixel (this runs on every frame the pipeline observes)."""
    depth = np.asarray(frame.depth, dtype=np.float64)
    valid = valid_depth_mask(depth)
    h, w = depth.shape[:2]
    k = frame.intrinsics
    pose = np.asarray(frame.cam_to_world, dtype=np.float64)
    r20, r21, r22 = (float(v) for v in pose[2, :3])
    ray_z = (r21 * (np.arange(h, dtype=np.float64) - k.cy) / k.fy)[:, None] + (
        r20 * (np.arange(w, dtype=np.float64) - k.cx) / k.fx
    )[None, :] + r22
    return depth[valid] * ray_z[valid] + float(pose[2, 3])


def table_depth_scale(frame: RGBDFrame, table_height: float, config: DepthScaleConfig | None = None) -> float | None:
    """The ratio observed depth / true depth, from where the camera sees the table; None when the table
    cannot be found (too little of it in view, or the camera not above it)."""
    cfg = config or DepthScaleConfig()
    camera_z = float(frame.cam_to_world[2, 3])
    if camera_z - table_height <= cfg.search_m:
        return None
    z = world_heights(frame)
    if len(z) == 0:
        return None
    needed = cfg.min_fraction * np.asarray(frame.depth).size
    near = z[np.abs(z - table_height) < cfg.search_m]
    if len(near) < needed:
        return None
    edges = np.arange(table_height - cfg.search_m, table_height + cfg.search_m + cfg.bin_m, cfg.bin_m)
    # Equal bins given as a count and a range: numpy's uniform path, which bins without sorting
    # (several times faster on a frame's heights; the same counts up to ties at an edge's last bit).
    counts, _ = np.histogram(near, bins=len(edges) - 1, range=(float(edges[0]), float(edges[-1])))
    peak = int(np.argmax(counts))
    mode = 0.5 * (edges[peak] + edges[peak + 1])
    table = near[np.abs(near - mode) < cfg.band_m]
    if len(table) < needed:
        return None
    observed = float(np.median(table))
    # world z of a point stretched by s about the camera: camera_z + s * (true_z - camera_z)
    return (camera_z - observed) / (camera_z - table_height)


def correct_depth_scale(
    frame: RGBDFrame, table_height: float, config: DepthScaleConfig | None = None
) -> tuple[RGBDFrame, float]:
    """The frame with its depth divided by :func:`table_depth_scale` (and ``meta["depth_scale"]`` saying
    by how much), and the ratio; the frame itself, and 1.0, when there is nothing to correct."""
    cfg = config or DepthScaleConfig()
    scale = table_depth_scale(frame, table_height, cfg)
    if scale is None or abs(scale - 1.0) < cfg.tolerance:
        return frame, 1.0
    depth = (np.asarray(frame.depth, dtype=np.float32) / np.float32(scale)).astype(np.float32)
    return replace(frame, depth=depth, meta={**frame.meta, "depth_scale": f"{scale:.4f}"}), scale
