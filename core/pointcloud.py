"""Back-projection of an RGB-D frame into a world-frame point image."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.frames import RGBDFrame


def valid_depth_mask(depth: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """True where depth is finite and strictly positive (NaN, inf, 0 and negatives are invalid)."""
    d = np.asarray(depth, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(d) & (d > 0.0)


def depth_to_points(
    frame: RGBDFrame,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """Back-project every pixel to the world frame.

    Returns ``(points_world, valid_mask)``: points (H, W, 3) float64 with NaN where the depth is
    invalid, and the (H, W) bool mask of valid pixels. Depth is metric along the OpenCV camera z axis.
    """
    depth = np.asarray(frame.depth, dtype=np.float64)
    h, w = depth.shape[:2]
    valid = valid_depth_mask(depth)
    intr = frame.intrinsics
    z = np.where(valid, depth, np.nan)
    u = np.arange(w, dtype=np.float64)[None, :]
    v = np.arange(h, dtype=np.float64)[:, None]
    x = (u - intr.cx) / intr.fx * z
    y = (v - intr.cy) / intr.fy * z
    cam = np.stack([x, y, z], axis=-1)  # (H, W, 3)
    t = np.asarray(frame.cam_to_world, dtype=np.float64)
    world = cam @ t[:3, :3].T + t[:3, 3]
    world[~valid] = np.nan
    return world, valid
