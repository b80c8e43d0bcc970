"""Sizes in metres whatever the camera: what a pixel covers, and the knobs that follow the cloud's sampling.

A pixel at camera depth z covers (z / fx) x (z / fy) of a surface facing the camera: :func:`pixel_areas`.
Object sizes the proposals test are surface areas in m^2 (``min_object_area``), summed over a mask's
pixels, so a 424x240 camera, a 1280x960 one, a wide lens and a near camera keep the same objects; a floor
in pixels (``min_object_pixels``) remains only for masks too small to crop at all.

The cloud's sampling: DBSCAN's voxel grid (``voxel_size``) and neighbourhood (``dbscan_eps``) assume the
points are denser than a voxel. A camera whose pixels cover more than a voxel at the objects' depth (a
low-resolution or wide camera far away) leaves voxels with one point each and neighbours too far apart to
make core points, so every object dissolves; :func:`for_sampling` then scales the grid and the
nearest-voxel reach by the pixel spacing over the voxel size, and the cluster's minimum voxel count down
by that ratio squared (the same surface). The neighbourhood follows the step between pixels on the
steepest surface it must hold together (``sampled_slope_deg``), which outgrows a voxel sooner: from then
on it scales with that step. Cameras that sample finer than that (the default one included) get the
config unchanged.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from perception.proposals.config import ProposalConfig


def pixel_areas(depth_z: npt.ArrayLike, fx: float, fy: float) -> npt.NDArray[np.float64]:
    """Per pixel, the m^2 it covers at its camera depth ``depth_z`` (metres along the optical axis)."""
    z = np.asarray(depth_z, dtype=np.float64)
    return z * z / (float(fx) * float(fy))


def min_pixels(areas: npt.NDArray[np.float64], config: ProposalConfig) -> int:
    """The pixel count that covers ``min_object_area`` at the mean footprint of ``areas`` (one mask's
    pixels), at least ``min_object_pixels``."""
    mean = float(np.mean(areas)) if len(areas) else 0.0
    need = math.ceil(config.min_object_area / mean) if mean > 0 else config.min_object_pixels
    return max(config.min_object_pixels, need)


def covers_min_area(areas: npt.NDArray[np.float64], config: ProposalConfig) -> bool:
    """Whether a mask whose pixels cover ``areas`` is big enough to be an object."""
    return len(areas) >= config.min_object_pixels and float(np.sum(areas)) >= config.min_object_area


def for_sampling(config: ProposalConfig, depth_z: npt.ArrayLike, fx: float, fy: float) -> ProposalConfig:
    """``config`` with its clustering scaled to the cloud's sampling (see the module): the median pixel
    spacing of ``depth_z`` (the points above the table) over ``voxel_size``, when that is above 1, and
    the neighbourhood by the spacing along a ``sampled_slope_deg`` surface over ``voxel_size``, when
    that is."""
    z = np.asarray(depth_z, dtype=np.float64)
    z = z[np.isfinite(z)]
    if not len(z):
        return config
    spacing = float(np.median(z)) / min(float(fx), float(fy))
    ratio = spacing / config.voxel_size
    slope_ratio = ratio / math.cos(math.radians(config.sampled_slope_deg))
    if slope_ratio <= 1.0:
        return config
    eps = config.dbscan_eps * slope_ratio
    if ratio <= 1.0:
        return replace(config, dbscan_eps=eps)
    return replace(
        config,
        voxel_size=config.voxel_size * ratio,
        dbscan_eps=eps,
        assign_max_distance=config.assign_max_distance * ratio,
        min_object_points=max(1, math.ceil(config.min_object_points / ratio**2)),
    )
