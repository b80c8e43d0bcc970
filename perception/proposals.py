"""Class-agnostic object proposals from one RGB-D frame (geometry only, no naming).

Method: back-project the depth image to world points (:func:`core.pointcloud.depth_to_points`'s
camera model, through per-pixel rays a :class:`RayCache` keeps per camera), find the table with RANSAC (the plane whose
normal is near world +Z), keep the points above it by a margin, cluster a voxel-downsampled copy with
DBSCAN, then give every valid full-resolution pixel above the table the label of its nearest clustered
voxel (KD-tree) so each proposal's mask follows the object's true pixels. From each mask: the 2D box,
the object cloud and colours, and an oriented 3D box (yaw from the minimum-area rectangle of the
footprint in the horizontal plane, z from the table up to the top point).
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt
import open3d as o3d
from scipy.spatial import KDTree

from core.detection import ObjectProposal
from core.frames import RGBDFrame
from core.geometry import rotation_about_z
from core.pointcloud import depth_to_points


@dataclass(frozen=True)
class ProposalConfig:
    """Knobs of :func:`propose_objects` (metres unless stated)."""

    voxel_size: float = 0.005
    """Voxel edge for the downsampled cloud used by RANSAC and DBSCAN."""
    plane_distance_threshold: float = 0.006
    """RANSAC inlier distance for the table plane."""
    plane_ransac_iterations: int = 300
    plane_max_tilt_deg: float = 20.0
    """A plane counts as the table only if its normal is within this angle of world +Z."""
    max_plane_attempts: int = 3
    """Planes extracted (largest first) when looking for the table."""
    plane_sample_points: int = 10_000
    """RANSAC runs on a random subsample of this many valid points."""
    table_min_fraction: float = 0.1
    """A horizontal plane must hold this fraction of the valid points to count as the table."""
    above_plane_margin: float = 0.005
    """Points must be at least this far above the table to belong to an object."""
    max_object_height: float = 0.5
    """Points higher than this above the table are ignored (robot arm, camera rig)."""
    dbscan_eps: float = 0.012
    dbscan_min_points: int = 8
    min_object_points: int = 15
    """Minimum voxel points in a cluster."""
    min_object_pixels: int = 40
    """Minimum full-resolution mask pixels."""
    max_object_extent: float = 0.6
    """Clusters wider than this (largest horizontal side) are not objects (walls, the table edge)."""
    assign_max_distance: float = 0.012
    """Full-resolution pixel -> nearest clustered voxel: farther than this stays unassigned."""
    grow_xy_radius: float = 0.002
    """Pixels in the margin band just above the table join an object when their horizontal position
    lies under that object's higher points (within this radius): recovers the bottom of the object's
    sides that the margin cut off, without taking the table around it. 0 disables."""
    grow_max_dz: float = 0.01
    """Only object points lower than margin + this vouch for band pixels under them."""
    split_touching: bool = True
    """Split clusters of touching objects along depth discontinuities and chromaticity edges."""
    split_depth_jump: float = 0.008
    """Neighbouring pixels whose camera depth differs by more than this (+1% of the depth) are an edge."""
    split_chroma_jump: float = 0.07
    """Neighbouring pixels whose chromaticity (r, g of r+g+b normalised) differs more are an edge;
    brightness (shading) is ignored, so the faces of one flat-coloured object do not split it."""
    split_min_fraction: float = 0.08
    """A part must hold this fraction of its cluster's pixels (and ``min_object_pixels``) to stand alone."""
    merge_fragments: bool = True
    """Merge a small cluster into a bigger one of the same colour nearby (a mug's handle seen apart
    from its body); objects in the sim stand at least 2 cm apart."""
    merge_distance: float = 0.015
    merge_max_fraction: float = 0.35
    """Only clusters with fewer pixels than this fraction of the bigger one are merged into it."""
    workspace_min: tuple[float, float, float] | None = None
    workspace_max: tuple[float, float, float] | None = None
    """Optional world-frame axis-aligned bounds; points outside are ignored."""
    exclude_boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()
    """Known fixtures as world-frame axis-aligned boxes (lo, hi): the robot's links at its current
    joint state, the tray's floor and walls. Points inside are masked out before clustering, the way
    a real cell filters its own robot from the camera cloud using the URDF and joint states."""
    max_scene_points: int = 60_000
    """Cap of the display scene cloud (uniform subsample)."""
    seed: int = 0


@dataclass
class ProposalSet:
    """What :func:`propose_objects` found.

    scene_points / scene_colors / scene_segment: a subsample (at most ``max_scene_points``) of all
    valid points for display, with the proposal id of each point or -1. table_plane: (a, b, c, d) with
    a*x + b*y + c*z + d = 0, unit normal pointing up, or None if no table was found.
    """

    proposals: list[ObjectProposal]
    scene_points: npt.NDArray[np.float64]
    scene_colors: npt.NDArray[np.uint8]
    scene_segment: npt.NDArray[np.int32]
    table_plane: tuple[float, float, float, float] | None
    timings_ms: dict[str, float] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.proposals)


def _empty_set(plane: tuple[float, float, float, float] | None = None) -> ProposalSet:
    return ProposalSet(
        proposals=[],
        scene_points=np.zeros((0, 3), np.float64),
        scene_colors=np.zeros((0, 3), np.uint8),
        scene_segment=np.zeros((0,), np.int32),
        table_plane=plane,
    )


def _rows(a: npt.NDArray, idx: npt.NDArray[np.int64]) -> npt.NDArray:
    """``a[idx]`` for integer row indices, as a new array (np.take along axis 0 gathers (N, 3) rows
    faster than fancy indexing)."""
    return np.take(a, idx, axis=0)


def _present(labels: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The sorted non-negative labels that occur (a bincount: faster than np.unique for this)."""
    valid = labels[labels >= 0]
    return np.flatnonzero(np.bincount(valid)) if len(valid) else np.zeros(0, np.int64)


def _to_o3d(points: npt.NDArray[np.float64]) -> o3d.geometry.PointCloud:
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pcd


def pixel_rays(frame: RGBDFrame) -> npt.NDArray[np.float64]:
    """(H*W, 3) world-frame ray per pixel, scaled so that point = ray * depth + camera centre: the
    back-projection (:func:`core.pointcloud.depth_to_points`) of unit depth from the camera's pose
    with its centre moved to the origin."""
    h, w = np.asarray(frame.depth).shape[:2]
    at_origin = np.array(frame.cam_to_world, dtype=np.float64)
    at_origin[:3, 3] = 0.0
    unit = replace(frame, depth=np.ones((h, w), np.float32), cam_to_world=at_origin, segmentation=None)
    return depth_to_points(unit)[0].reshape(-1, 3)


class RayCache:
    """Per-pixel rays (:func:`pixel_rays`) kept per camera (intrinsics and pose): a fixed camera (the
    sim's, a mounted one) computes them once. Holds at most ``max_cameras``, oldest dropped first;
    thread-safe. Whoever proposes on many frames owns one (the :class:`~perception.detector.Detector`
    does) and passes it to :func:`propose_objects`."""

    def __init__(self, max_cameras: int = 8) -> None:
        self.max_cameras = int(max_cameras)
        self._rays: OrderedDict[tuple[object, ...], npt.NDArray[np.float64]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._rays)

    def rays(self, frame: RGBDFrame) -> npt.NDArray[np.float64]:
        intr = frame.intrinsics
        pose = np.ascontiguousarray(frame.cam_to_world, dtype=np.float64)
        key = (intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy, pose.tobytes())
        with self._lock:
            rays = self._rays.get(key)
        if rays is None:
            rays = pixel_rays(frame)
            rays.flags.writeable = False
            with self._lock:
                self._rays[key] = rays
                while len(self._rays) > self.max_cameras:
                    self._rays.popitem(last=False)
        return rays


def valid_points(frame: RGBDFrame, rays: RayCache | None = None) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """(flat pixel indices, (N, 3) world points) of the pixels with valid depth (finite, > 0).

    The points of :func:`core.pointcloud.depth_to_points` at the valid pixels, computed on those
    pixels only from per-pixel rays (``rays`` caches them per camera) and without BLAS: a (N, 3) x
    (3, 3) product goes through multithreaded OpenBLAS, which is slow on a loaded 2-core machine.
    """
    depth = np.asarray(frame.depth)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    flat_idx = np.flatnonzero(valid.ravel())
    z = depth.ravel()[flat_idx].astype(np.float64)
    pts = _rows(rays.rays(frame) if rays is not None else pixel_rays(frame), flat_idx)
    pts *= z[:, None]
    pts += np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3]
    return flat_idx, pts


def _plane_height(
    points: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | tuple[float, float, float, float]
) -> npt.NDArray[np.float64]:
    """Signed distance a*x + b*y + c*z + d of each point (elementwise: no BLAS, see valid_points)."""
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


def find_table_plane(
    points: npt.NDArray[np.float64], config: ProposalConfig
) -> tuple[float, float, float, float] | None:
    """The table in an (N, 3) world cloud: the highest large near-horizontal RANSAC plane.

    Planes are extracted largest first (up to ``max_plane_attempts``) from a random subsample of
    ``plane_sample_points``; a horizontal one (normal within ``plane_max_tilt_deg`` of +Z) holding at
    least ``table_min_fraction`` of the points is a candidate, and the highest candidate wins (a floor
    seen beyond the table edge is lower). The winner is refit by least squares on all its inliers.
    """
    if len(points) < 3:
        return None
    rng = np.random.default_rng(config.seed)
    sample = points
    if len(points) > config.plane_sample_points:
        # With replacement: a draw without it permutes every point; RANSAC does not mind repeats.
        sample = _rows(points, rng.integers(0, len(points), config.plane_sample_points))
    o3d.utility.random.seed(config.seed)
    remaining = sample
    cos_tilt = np.cos(np.deg2rad(config.plane_max_tilt_deg))
    min_inliers = max(3, int(config.table_min_fraction * len(sample)))
    candidates: list[npt.NDArray[np.float64]] = []
    for _ in range(config.max_plane_attempts):
        if len(remaining) < min_inliers:
            break
        model, inliers = _to_o3d(remaining).segment_plane(
            distance_threshold=config.plane_distance_threshold,
            ransac_n=3,
            num_iterations=config.plane_ransac_iterations,
        )
        inliers = np.asarray(inliers, dtype=np.int64)
        if len(inliers) < min_inliers:
            break
        n = np.asarray(model[:3], dtype=np.float64)
        norm = np.linalg.norm(n) + 1e-12
        if abs(n[2]) / norm >= cos_tilt:
            sign = 1.0 if n[2] > 0 else -1.0
            candidates.append(np.asarray(np.append(sign * n / norm, sign * float(model[3]) / norm), dtype=np.float64))
        keep = np.ones(len(remaining), bool)
        keep[inliers] = False
        remaining = remaining[keep]
    if not candidates:
        return None
    # Highest plane: height at the origin is -d / c.
    best = max(candidates, key=lambda pl: -pl[3] / pl[2])
    dist = np.abs(_plane_height(points, best))
    inl = _rows(points, np.flatnonzero(dist < config.plane_distance_threshold))
    if len(inl) > 20_000:
        inl = _rows(inl, rng.integers(0, len(inl), 20_000))
    if len(inl) >= 3:
        refined = _refine_plane(inl)
        if refined[2] >= cos_tilt:
            best = refined
    a, b, c, d = (float(x) for x in best)
    return a, b, c, d


def _oriented_box(
    points: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | None
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(center, extents, rotation) of a yaw-only box: footprint rectangle in xy, z from table to top."""
    xy = points[:, :2].astype(np.float32)
    if len(points) >= 3:
        (cx, cy), (w, h), angle = cv2.minAreaRect(xy)
        yaw = np.deg2rad(angle)
        if h > w:  # x axis along the longer side
            w, h = h, w
            yaw += np.pi / 2
        yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
    else:
        cx, cy = points[:, :2].mean(axis=0)
        w = h = 0.0
        yaw = 0.0
    top = float(points[:, 2].max())
    if plane is not None and abs(plane[2]) > 1e-6:
        bottom = float(-(plane[0] * cx + plane[1] * cy + plane[3]) / plane[2])
        bottom = min(bottom, float(points[:, 2].min()))
    else:
        bottom = float(points[:, 2].min())
    center = np.array([cx, cy, 0.5 * (top + bottom)], dtype=np.float64)
    extents = np.array([max(w, 1e-4), max(h, 1e-4), max(top - bottom, 1e-4)], dtype=np.float64)
    return center, extents, rotation_about_z(float(yaw))


def propose_objects(frame: RGBDFrame, config: ProposalConfig | None = None, rays: RayCache | None = None) -> ProposalSet:
    """Find the objects standing on the table in ``frame``. Never raises on empty/invalid depth.

    config: the knobs (default ``ProposalConfig()``). rays: a :class:`RayCache` to reuse the camera's
    per-pixel rays across calls (without one they are computed for this call).
    """
    config = ProposalConfig() if config is None else config
    t0 = time.perf_counter()
    h, w = np.asarray(frame.depth).shape[:2]
    flat_idx, pts = valid_points(frame, rays)
    # Workspace bounds and fixture boxes, on the valid points only, one coordinate column at a time
    # (not a per-box test over the whole (H, W, 3) image: the robot's links are many boxes).
    keep = np.ones(len(pts), dtype=bool)
    x, y, z = (np.ascontiguousarray(pts[:, k]) for k in range(3))
    if config.workspace_min is not None:
        lo = config.workspace_min
        keep &= (x >= lo[0]) & (y >= lo[1]) & (z >= lo[2])
    if config.workspace_max is not None:
        hi = config.workspace_max
        keep &= (x <= hi[0]) & (y <= hi[1]) & (z <= hi[2])
    if config.exclude_boxes:
        # Test each box only on the points inside the union of all boxes' bounds.
        lo_all = np.min([b[0] for b in config.exclude_boxes], axis=0)
        hi_all = np.max([b[1] for b in config.exclude_boxes], axis=0)
        near = np.flatnonzero(
            (x >= lo_all[0]) & (x <= hi_all[0]) & (y >= lo_all[1]) & (y <= hi_all[1]) & (z >= lo_all[2]) & (z <= hi_all[2])
        )
        xn, yn, zn = x[near], y[near], z[near]
        drop = np.zeros(len(near), dtype=bool)
        for lo_b, hi_b in config.exclude_boxes:
            drop |= (xn >= lo_b[0]) & (xn <= hi_b[0]) & (yn >= lo_b[1]) & (yn <= hi_b[1]) & (zn >= lo_b[2]) & (zn <= hi_b[2])
        keep[near[drop]] = False
    if not keep.all():
        kept = np.flatnonzero(keep)
        flat_idx, pts = flat_idx[kept], _rows(pts, kept)
    if len(flat_idx) < 3:
        return _empty_set()
    cols = _rows(np.asarray(frame.rgb, dtype=np.uint8).reshape(-1, 3), flat_idx)

    # Scene subsample for display (labels filled in at the end).
    if len(pts) > config.max_scene_points:
        # Evenly spaced in image order: as uniform over the scene as a random draw, without permuting
        # every point (n > max, so the step exceeds 1 and no index repeats).
        scene_sel = np.linspace(0, len(pts) - 1, config.max_scene_points).astype(np.int64)
    else:
        scene_sel = np.arange(len(pts))

    timings: dict[str, float] = {"points": (time.perf_counter() - t0) * 1e3}
    t1 = time.perf_counter()
    plane_t = find_table_plane(pts, config)
    timings["plane"] = (time.perf_counter() - t1) * 1e3

    if plane_t is not None:
        plane = np.asarray(plane_t, dtype=np.float64)
        height = _plane_height(pts, plane)
    else:
        plane = None
        # No table: measure height from the lowest points (robust low percentile).
        height = pts[:, 2] - np.percentile(pts[:, 2], 1.0)
    above = (height > config.above_plane_margin) & (height < config.max_object_height)
    above_idx = np.flatnonzero(above)
    labels_full = np.full(len(pts), -1, dtype=np.int64)
    proposals: list[ObjectProposal] = []

    if len(above_idx) >= config.min_object_points:
        t2 = time.perf_counter()
        above_pts = _rows(pts, above_idx)
        down_obj, voxel_of = _voxelise(above_pts, config.voxel_size)
        if len(down_obj) >= config.dbscan_min_points:
            vlabels = np.asarray(
                _to_o3d(down_obj).cluster_dbscan(
                    eps=config.dbscan_eps, min_points=config.dbscan_min_points, print_progress=False
                ),
                dtype=np.int64,
            )
        else:
            vlabels = np.full(len(down_obj), -1, np.int64)
        if len(vlabels) and vlabels.max() >= 0:
            counts = np.bincount(vlabels[vlabels >= 0])
            good = counts >= config.min_object_points
            vlabels = np.where((vlabels >= 0) & good[np.clip(vlabels, 0, None)], vlabels, -1)
        timings["cluster"] = (time.perf_counter() - t2) * 1e3
        keep = vlabels >= 0
        if keep.any():
            t3 = time.perf_counter()
            # A point takes its voxel's cluster; points of unclustered voxels take the nearest
            # clustered voxel's within assign_max_distance (cheaper than a KD-tree query per point).
            point_labels = vlabels[voxel_of]
            loose = np.flatnonzero(point_labels < 0)
            if len(loose):
                tree = KDTree(down_obj[keep])
                dist, nn = tree.query(above_pts[loose], k=1, distance_upper_bound=config.assign_max_distance)
                ok = np.isfinite(dist)
                point_labels[loose[ok]] = vlabels[keep][np.asarray(nn)[ok]]
            labels_full[above_idx] = point_labels
            if config.grow_xy_radius > 0:
                _grow_into_band(pts, height, flat_idx, labels_full, (h, w), config)
            timings["assign"] = (time.perf_counter() - t3) * 1e3
            if config.merge_fragments:
                _merge_fragments(pts, cols, labels_full, config)
            if config.split_touching:
                t4 = time.perf_counter()
                _split_touching(frame, flat_idx, pts, labels_full, (h, w), config)
                timings["split"] = (time.perf_counter() - t4) * 1e3
            t5 = time.perf_counter()
            proposals, labels_full = _build_proposals(
                frame, flat_idx, pts, cols, labels_full, plane, (h, w), config
            )
            timings["build"] = (time.perf_counter() - t5) * 1e3

    seg = labels_full[scene_sel].astype(np.int32)
    timings["total"] = (time.perf_counter() - t0) * 1e3
    return ProposalSet(
        proposals=proposals,
        scene_points=_rows(pts, scene_sel),
        scene_colors=_rows(cols, scene_sel),
        scene_segment=seg,
        table_plane=plane_t,
        timings_ms=timings,
    )


def _voxelise(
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


def _grow_into_band(
    pts: npt.NDArray[np.float64],
    height: npt.NDArray[np.float64],
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    shape: tuple[int, int],
    config: ProposalConfig,
) -> None:
    """Label (in place) band pixels that sit vertically under an object's points."""
    h, w = shape
    lab_sel = np.flatnonzero(labels_full >= 0)
    if len(lab_sel) == 0:
        return
    vv, uu = np.divmod(flat_idx[lab_sel], w)
    near = np.zeros((h, w), dtype=bool)
    pad = 6
    labs = labels_full[lab_sel]
    for lab in _present(labs):
        m = labs == lab
        near[max(0, vv[m].min() - pad): vv[m].max() + pad + 1, max(0, uu[m].min() - pad): uu[m].max() + pad + 1] = True
    band = (
        (labels_full < 0)
        & (height > -config.plane_distance_threshold)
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


def _chroma_of(cols: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64] | None:
    c = cols.astype(np.float64)
    total = c.sum(axis=1)
    ok = total > 90.0
    if ok.sum() < 10:
        return None
    return np.median(c[ok, :2] / total[ok, None], axis=0)


def _merge_fragments(
    pts: npt.NDArray[np.float64], cols: npt.NDArray[np.uint8], labels_full: npt.NDArray[np.int64], config: ProposalConfig
) -> None:
    """Relabel (in place) small clusters that are fragments of a bigger same-coloured neighbour."""
    labs, counts = np.unique(labels_full[labels_full >= 0], return_counts=True)
    if len(labs) < 2:
        return
    members = {int(lab): np.flatnonzero(labels_full == lab) for lab in labs}
    chroma = {lab: _chroma_of(_rows(cols, idx)) for lab, idx in members.items()}
    trees: dict[int, KDTree] = {}

    def tree_of(lab: int) -> KDTree:
        # Built only for pairs that pass the size and colour tests (most frames have none).
        if lab not in trees:
            idx = members[lab]
            sample = idx[np.linspace(0, len(idx) - 1, min(len(idx), 1500)).astype(np.int64)]
            trees[lab] = KDTree(_rows(pts, sample))
        return trees[lab]

    size = dict(zip((int(v) for v in labs), (int(c) for c in counts), strict=True))
    for small in sorted(size, key=lambda lab: size[lab]):
        chroma_s = chroma[small]
        best = None
        for big in sorted(size, key=lambda lab: size[lab], reverse=True):
            if big == small or size[small] >= config.merge_max_fraction * size[big]:
                continue
            chroma_b = chroma[big]
            if (chroma_s is None) != (chroma_b is None):
                continue
            if chroma_s is not None and chroma_b is not None and np.linalg.norm(chroma_s - chroma_b) >= config.split_chroma_jump:
                continue
            if tree_of(small).sparse_distance_matrix(tree_of(big), config.merge_distance, output_type="ndarray").size:
                best = big
                break
        if best is not None:
            labels_full[members[small]] = best
            members[best] = np.concatenate([members[best], members.pop(small)])
            trees.pop(best, None)  # rebuilt from the merged points when next needed
            size[best] += size.pop(small)


def _split_touching(
    frame: RGBDFrame,
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    labels_full: npt.NDArray[np.int64],
    shape: tuple[int, int],
    config: ProposalConfig,
) -> None:
    """Split (in place) clusters that hold several touching objects.

    DBSCAN joins objects that touch. Inside each cluster's image mask, pixels next to a depth
    discontinuity or a chromaticity edge are marked; the connected parts of what is left that hold at
    least ``split_min_fraction`` of the cluster become separate objects, and every pixel of the
    cluster joins the part whose 3D points are nearest. Chromaticity (colour with brightness divided
    out) changes between two differently coloured objects but not across the shaded faces of one;
    depth jumps where one object stands in front of another, but also inside one object (a mug's
    inside seen past its rim), so parts whose median chromaticities agree are merged again and parts
    too dark to have a colour join the largest part. Limitation: touching objects of the same colour
    (or black ones) stay one proposal.
    """
    _, w = shape
    next_label = int(labels_full.max()) + 1
    depth_full = np.asarray(frame.depth)
    rgb_full = np.asarray(frame.rgb)
    for lab in _present(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        min_part = max(config.min_object_pixels, int(config.split_min_fraction * len(sel)))
        if len(sel) < 2 * min_part:
            continue
        vv, uu = np.divmod(flat_idx[sel], w)
        v0, u0 = int(vv.min()), int(uu.min())
        hh, ww = int(vv.max()) - v0 + 1, int(uu.max()) - u0 + 1
        m = np.zeros((hh, ww), dtype=bool)
        m[vv - v0, uu - u0] = True
        z = np.where(m, depth_full[v0 : v0 + hh, u0 : u0 + ww].astype(np.float64), np.nan)
        rgb = rgb_full[v0 : v0 + hh, u0 : u0 + ww].astype(np.float64)
        total = rgb.sum(axis=-1)
        chroma = rgb[..., :2] / np.maximum(total, 1e-6)[..., None]
        chroma_ok = m & (total > 90.0)
        edge = np.zeros((hh, ww), dtype=bool)
        with np.errstate(invalid="ignore"):
            for axis in (0, 1):
                za, zb = (z[1:, :], z[:-1, :]) if axis == 0 else (z[:, 1:], z[:, :-1])
                ca, cb = (chroma[1:, :], chroma[:-1, :]) if axis == 0 else (chroma[:, 1:], chroma[:, :-1])
                oka, okb = (chroma_ok[1:, :], chroma_ok[:-1, :]) if axis == 0 else (chroma_ok[:, 1:], chroma_ok[:, :-1])
                jump = np.abs(za - zb) > config.split_depth_jump + 0.01 * np.fmin(za, zb)
                cjump = oka & okb & (np.linalg.norm(ca - cb, axis=-1) > config.split_chroma_jump)
                e = np.nan_to_num(jump, nan=False).astype(bool) | cjump
                if axis == 0:
                    edge[1:, :] |= e
                    edge[:-1, :] |= e
                else:
                    edge[:, 1:] |= e
                    edge[:, :-1] |= e
        if not edge.any():
            continue
        edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        interior = (m & ~edge).astype(np.uint8)
        n, comp = cv2.connectedComponents(interior, connectivity=4)
        if n <= 2:
            continue
        sizes = np.bincount(comp[interior > 0], minlength=n)
        seeds = [c for c in range(1, n) if sizes[c] >= min_part]
        if len(seeds) < 2:
            continue
        # Parts of one colour are one object (a mug's inside seen past its rim, a duck's head over its
        # body: depth jumps inside one object); parts too dark to have a colour join the biggest part.
        med: list[np.ndarray | None] = []
        for c in seeds:
            ok = (comp == c) & chroma_ok
            med.append(np.median(chroma[ok], axis=0) if ok.sum() >= min_part // 2 else None)
        groups: list[list[int]] = []
        for k in sorted(range(len(seeds)), key=lambda k: -sizes[seeds[k]]):
            if med[k] is None:  # no colour to tell it apart: part of the biggest group
                if not groups:
                    groups.append([])
                groups[0].append(k)
                continue
            for g in groups:
                ref = next((med[j] for j in g if med[j] is not None), None)
                if ref is None or np.linalg.norm(med[k] - ref) < config.split_chroma_jump:
                    g.append(k)
                    break
            else:
                groups.append([k])
        if len(groups) < 2:
            continue
        group_of = {seeds[k]: gi for gi, g in enumerate(groups) for k in g}
        # Each cluster pixel joins the seed part with the nearest 3D point.
        comp_of_sel = comp[vv - v0, uu - u0]
        seed_pts, seed_lab = [], []
        for c in seeds:
            idx = np.flatnonzero(comp_of_sel == c)
            if len(idx) > 3000:
                idx = idx[np.linspace(0, len(idx) - 1, 3000).astype(np.int64)]
            seed_pts.append(pts[sel[idx]])
            seed_lab.append(np.full(len(idx), group_of[c]))
        tree = KDTree(np.concatenate(seed_pts))
        _, nn = tree.query(pts[sel], k=1)
        part = np.concatenate(seed_lab)[nn]
        for k in range(1, len(groups)):
            labels_full[sel[part == k]] = next_label
            next_label += 1


def _build_proposals(
    frame: RGBDFrame,
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    cols: npt.NDArray[np.uint8],
    labels_full: npt.NDArray[np.int64],
    plane: npt.NDArray[np.float64] | None,
    shape: tuple[int, int],
    config: ProposalConfig,
) -> tuple[list[ObjectProposal], npt.NDArray[np.int64]]:
    """Per-cluster masks, boxes and clouds; ids renumbered 0.. left to right in the image."""
    h, w = shape
    candidates = []
    for lab in _present(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        if len(sel) < config.min_object_pixels:
            continue
        opts = _rows(pts, sel)
        center, extents, rot = _oriented_box(opts, plane)
        if max(extents[0], extents[1]) > config.max_object_extent:
            continue
        pix = flat_idx[sel]
        vv, uu = np.divmod(pix, w)
        candidates.append((float(uu.mean()), lab, sel, vv, uu, center, extents, rot))
    candidates.sort(key=lambda c: c[0])
    new_labels = np.full_like(labels_full, -1)
    proposals: list[ObjectProposal] = []
    for pid, (_, _lab, sel, vv, uu, center, extents, rot) in enumerate(candidates):
        mask = np.zeros((h, w), dtype=bool)
        mask[vv, uu] = True
        box = (int(uu.min()), int(vv.min()), int(uu.max()) + 1, int(vv.max()) + 1)
        new_labels[sel] = pid
        proposals.append(
            ObjectProposal(
                proposal_id=pid,
                mask=mask,
                box_xyxy=box,
                points=_rows(pts, sel),
                colors=_rows(cols, sel),
                center=center,
                extents=extents,
                rotation=rot,
            )
        )
    return proposals, new_labels
