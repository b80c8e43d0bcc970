"""Clustering the points above the table into objects: DBSCAN on a voxel grid, every point labelled
from its voxel (or the nearest clustered one), then the margin band under each object's walls grown back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from perception.proposals.arrays import present_labels, to_open3d
from perception.proposals.config import ProposalConfig

BAND_SEARCH_PAD = 6
"""Band pixels are looked for only within this many pixels of an object's image box."""


@dataclass(frozen=True)
class VoxelClusters:
    """DBSCAN's clusters of a cloud's voxels.

    points: the (N, 3) clustered cloud. centroids: (V, 3) voxel centroids. voxel_labels: (V,) cluster
    of each voxel, -1 for noise and for clusters under ``min_object_points``. voxel_of: (N,) voxel of
    each point.
    """

    points: npt.NDArray[np.float64]
    centroids: npt.NDArray[np.float64]
    voxel_labels: npt.NDArray[np.int64]
    voxel_of: npt.NDArray[np.int64]

    def any(self) -> bool:
        """Whether any voxel is in a cluster."""
        return bool((self.voxel_labels >= 0).any())


def voxelise(
    points: npt.NDArray[np.float64], voxel: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """(voxel centroids (V, 3), voxel index of every point (N,)) on a grid of ``voxel`` metres,
    ordered by voxel key (so the result does not depend on a hash map's order)."""
    lo = points.min(axis=0) - 0.5 * voxel
    key = np.floor((points - lo) / voxel).astype(np.int64)
    dims = key.max(axis=0) + 1
    flat = (key[:, 0] * dims[1] + key[:, 1]) * dims[2] + key[:, 2]
    _, voxel_of = np.unique(flat, return_inverse=True)
    voxel_of = voxel_of.ravel()
    counts = np.bincount(voxel_of).astype(np.float64)
    centroids = np.stack([np.bincount(voxel_of, weights=points[:, k]) for k in range(3)], axis=1) / counts[:, None]
    return centroids, voxel_of


def cluster_voxels(points: npt.NDArray[np.float64], config: ProposalConfig) -> VoxelClusters:
    """DBSCAN (``dbscan_eps``, ``dbscan_min_points``) on the ``voxel_size`` voxel centroids of
    ``points``; clusters of fewer than ``min_object_points`` voxels are unlabelled."""
    centroids, voxel_of = voxelise(points, config.voxel_size)
    if len(centroids) >= config.dbscan_min_points:
        labels = np.asarray(
            to_open3d(centroids).cluster_dbscan(
                eps=config.dbscan_eps, min_points=config.dbscan_min_points, print_progress=False
            ),
            dtype=np.int64,
        )
    else:
        labels = np.full(len(centroids), -1, np.int64)
    if len(labels) and labels.max() >= 0:
        counts = np.bincount(labels[labels >= 0])
        good = counts >= config.min_object_points
        labels = np.where((labels >= 0) & good[np.clip(labels, 0, None)], labels, -1)
    return VoxelClusters(points=points, centroids=centroids, voxel_labels=labels, voxel_of=voxel_of)


def label_points(clusters: VoxelClusters, max_distance: float) -> npt.NDArray[np.int64]:
    """Per point of the clustered cloud, its cluster (-1: none). A point takes its voxel's cluster;
    points of unclustered voxels take the nearest clustered voxel's within ``max_distance`` (cheaper
    than a KD-tree query per point)."""
    clustered = clusters.voxel_labels >= 0
    labels = clusters.voxel_labels[clusters.voxel_of]
    loose = np.flatnonzero(labels < 0)
    if len(loose):
        tree = KDTree(clusters.centroids[clustered])
        dist, nn = tree.query(clusters.points[loose], k=1, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        labels[loose[ok]] = clusters.voxel_labels[clustered][np.asarray(nn)[ok]]
    return labels


def grow_into_band(
    pts: npt.NDArray[np.float64],
    height: npt.NDArray[np.float64],
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    shape: tuple[int, int],
    config: ProposalConfig,
    noise_sigma: float = 0.0,
) -> None:
    """Label (in place) the pixels of the margin band (from ``grow_min_height`` above the table, or the
    table's ``noise_sigma`` where that is more, up to ``above_plane_margin``) near an object that sit
    vertically under one of its low points (within ``grow_xy_radius``): the bottom of its walls, which
    the margin cut off. A pixel within the table's own noise of it is table."""
    h, w = shape
    lab_sel = np.flatnonzero(labels_full >= 0)
    if len(lab_sel) == 0:
        return
    vv, uu = np.divmod(flat_idx[lab_sel], w)
    near = np.zeros((h, w), dtype=bool)
    pad = BAND_SEARCH_PAD
    labs = labels_full[lab_sel]
    for lab in present_labels(labs):
        m = labs == lab
        near[max(0, vv[m].min() - pad): vv[m].max() + pad + 1, max(0, uu[m].min() - pad): uu[m].max() + pad + 1] = True
    band = (
        (labels_full < 0)
        & (height > max(config.grow_min_height, noise_sigma))
        & (height <= config.above_plane_margin)
        & near.ravel()[flat_idx]
    )
    band_sel = np.flatnonzero(band)
    if len(band_sel) == 0:
        return
    # Only low object points (a wall rising from the table) vouch for the band under them: table seen
    # beneath an overhang (a ball's belly) lies under high points only and stays table.
    low = height[lab_sel] < config.above_plane_margin + config.grow_max_dz
    if not low.any():
        return
    tree = KDTree(pts[lab_sel[low], :2])
    dist, nn = tree.query(pts[band_sel, :2], k=1, distance_upper_bound=config.grow_xy_radius)
    ok = np.isfinite(dist)
    labels_full[band_sel[ok]] = labs[low][np.asarray(nn)[ok]]
