"""The table: a seeded RANSAC search for the highest large near-horizontal plane, refit by least squares."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import open3d as o3d

from perception.proposals.arrays import take_rows, to_open3d
from perception.proposals.config import ProposalConfig

Plane = tuple[float, float, float, float]
"""(a, b, c, d) with a*x + b*y + c*z + d = 0 and a unit normal pointing up."""

REFIT_MAX_POINTS = 20_000
"""The least-squares refit uses at most this many of the plane's inliers (a random draw)."""


def plane_height(points: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | Plane) -> npt.NDArray[np.float64]:
    """Signed distance a*x + b*y + c*z + d of each point (elementwise, for the reason given in
    :func:`~perception.proposals.points.valid_points`)."""
    a, b, c, d = (float(v) for v in plane)
    return points[:, 0] * a + points[:, 1] * b + points[:, 2] * c + d


def _refine_plane(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Least-squares plane through points -> (a, b, c, d), unit normal with c >= 0."""
    centroid = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centroid, full_matrices=False)
    n = vt[-1]
    if n[2] < 0:
        n = -n
    return np.array([n[0], n[1], n[2], -float(n @ centroid)])


def _seeded_plane_ransac(cloud: o3d.geometry.PointCloud, config: ProposalConfig) -> tuple[list[float], list[int]]:
    """open3d's RANSAC plane on one thread. On several, its seeded draws are shared between the
    threads in the order they run, so the same seed can give another plane, and a frame's proposals
    would differ from run to run."""
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)
    try:
        model, inliers = cloud.segment_plane(
            distance_threshold=config.plane_distance_threshold,
            ransac_n=3,
            num_iterations=config.plane_ransac_iterations,
        )
    finally:
        o3d.utility.set_max_threads(threads)
    return list(model), list(inliers)


def find_table_plane(
    points: npt.NDArray[np.float64], config: ProposalConfig, subset: npt.NDArray[np.int64] | None = None
) -> Plane | None:
    """The table in an (N, 3) world cloud: the highest large near-horizontal RANSAC plane.

    Planes are extracted largest first (up to ``max_plane_attempts``, stopping once a horizontal one
    holds half the points) from a random subsample of ``plane_sample_points``; a horizontal one
    (normal within ``plane_max_tilt_deg`` of +Z) holding at least ``table_min_fraction`` of the points
    is a candidate, and the highest candidate wins (a floor seen beyond the table edge is lower). The
    winner is refit by least squares on all its inliers. subset: fit on ``points[subset]`` only (sorted
    indices; the same result as passing that subset, without copying it).
    """
    n_pts = len(points) if subset is None else len(subset)
    if n_pts < 3:
        return None
    rng = np.random.default_rng(config.seed)
    if n_pts > config.plane_sample_points:
        # With replacement: a draw without it permutes every point; RANSAC does not mind repeats.
        draw = rng.integers(0, n_pts, config.plane_sample_points)
        sample = take_rows(points, draw if subset is None else subset[draw])
    else:
        sample = points if subset is None else take_rows(points, subset)
    o3d.utility.random.seed(config.seed)
    remaining = sample
    cos_tilt = np.cos(np.deg2rad(config.plane_max_tilt_deg))
    min_inliers = max(3, int(config.table_min_fraction * len(sample)))
    candidates: list[npt.NDArray[np.float64]] = []
    for _ in range(config.max_plane_attempts):
        if len(remaining) < min_inliers:
            break
        model, inliers = _seeded_plane_ransac(to_open3d(remaining), config)
        inliers = np.asarray(inliers, dtype=np.int64)
        if len(inliers) < min_inliers:
            break
        n = np.asarray(model[:3], dtype=np.float64)
        norm = np.linalg.norm(n) + 1e-12
        if abs(n[2]) / norm >= cos_tilt:
            sign = 1.0 if n[2] > 0 else -1.0
            candidates.append(np.asarray(np.append(sign * n / norm, sign * float(model[3]) / norm), dtype=np.float64))
            if len(inliers) >= 0.5 * len(sample):  # the table: nothing else can hold that much
                break
        keep = np.ones(len(remaining), bool)
        keep[inliers] = False
        remaining = remaining[keep]
    if not candidates:
        return None
    # Highest plane: height at the origin is -d / c.
    best = max(candidates, key=lambda pl: -pl[3] / pl[2])
    dist = np.abs(plane_height(points, best))
    close = dist < config.plane_distance_threshold
    inl = take_rows(points, np.flatnonzero(close) if subset is None else subset[close[subset]])
    if len(inl) > REFIT_MAX_POINTS:
        inl = take_rows(inl, rng.integers(0, len(inl), REFIT_MAX_POINTS))
    if len(inl) >= 3:
        refined = _refine_plane(inl)
        if refined[2] >= cos_tilt:
            best = refined
    a, b, c, d = (float(x) for x in best)
    return a, b, c, d
