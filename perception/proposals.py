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
    split_concave_deg: float = 0.0
    """Normals that turn towards each other by more than this (degrees) mark a concave crease, where two
    objects meet without a depth jump (noise-free frames; 0, the default, disables: at 40 degrees the
    catalog's ducks, teddies and mugs crease too, 47 fragment proposals in 30 development scenes
    instead of 6; for boxes pushed together, with ``split_same_colour``)."""
    split_same_colour: bool = False
    """Keep parts of one colour apart (two touching red cubes, one behind the other) unless a part stands
    over the others' footprint (``same_colour_overlap``): then they are one object seen with a depth jump
    inside it (a mug's inside past its rim). Off by default: a mug's handle and a duck's head lie
    beside their bodies' footprints (16 fragment proposals in 30 development scenes instead of 6).
    Objects stacked on a larger one of the same colour stay one proposal either way."""
    same_colour_overlap: float = 0.5
    """The fraction of a same-coloured part's points (xy) inside the convex hull of the others' at or
    above which it belongs to them."""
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
    noise_adaptive: bool = True
    """Measure the depth noise on the table (robust spread of the table points' heights) and, when it
    exceeds ``noise_floor``, switch the noise-aware steps on (see :func:`propose_objects`). A noise-free
    frame takes exactly the noise-free path."""
    noise_floor: float = 0.001
    """Table height spread (m, 1.4826 x MAD) above which a frame counts as noisy."""
    noise_margin_sigmas: float = 2.0
    """Noisy frames: points must stand this many noise sigmas above the table (at least
    ``above_plane_margin``) to belong to an object."""
    core_window: int = 9
    """Noisy frames: side (pixels) of the window over which heights are averaged for the core test."""
    core_sigmas: float = 5.0
    """Noisy frames: a cluster is an object only if it holds ``core_min_pixels`` pixels whose
    window-averaged height clears this many sigmas of the averaged table noise (and the margin):
    bumps of the noise field are small and only a few pixels wide, objects are neither."""
    core_min_pixels: int = 12
    core_contrast: float = 12.0
    """Noisy frames: median RGB distance (0-255) from a thin cluster's pixels to the nearest colour of
    the table around it above which it is an object, not a bump of the noise (see ``core_sigmas``)."""
    flying_jump: float = 0.01
    """Noisy frames: a pixel whose depth differs from the median of its 3x3 neighbourhood by more than
    this (or 4 noise sigmas) is a flying pixel (a mixed return at an edge) and is dropped."""
    object_smoothing: int = 7
    """Noisy frames: window (pixels) over which an object's depth is averaged (its own pixels only)
    before its cloud and 3D box are computed; 0 or 1 disables."""
    box_trim: float = 0.005
    """Noisy frames: the fraction of an object's points ignored at each end of each horizontal 3D box
    axis (more would cut a mug's handle off its box)."""
    box_trim_top: float = 0.02
    """Noisy frames: the fraction of an object's points ignored at its top."""
    fill_holes: bool = True
    """Noisy frames: pixels with no depth (dropouts, projector shadow) enclosed by an object's mask
    (a 5x5 closing) join it, so dropouts do not punch holes in masks."""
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
    noise_sigma: float = 0.0
    """Measured spread (m) of the table points' heights; above ``noise_floor`` the noise-aware steps ran."""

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


def _seeded_plane_ransac(cloud: o3d.geometry.PointCloud, config: ProposalConfig) -> tuple[list[float], list[int]]:
    """open3d's RANSAC plane on one thread. On several, its seeded draws are shared between the
    threads in the order they run, so the same seed gives another plane now and then (about one call
    in ten, in a check on a table-and-box cloud), and a frame's proposals differ from run to run."""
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
) -> tuple[float, float, float, float] | None:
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
        sample = _rows(points, draw if subset is None else subset[draw])
    else:
        sample = points if subset is None else _rows(points, subset)
    o3d.utility.random.seed(config.seed)
    remaining = sample
    cos_tilt = np.cos(np.deg2rad(config.plane_max_tilt_deg))
    min_inliers = max(3, int(config.table_min_fraction * len(sample)))
    candidates: list[npt.NDArray[np.float64]] = []
    for _ in range(config.max_plane_attempts):
        if len(remaining) < min_inliers:
            break
        model, inliers = _seeded_plane_ransac(_to_o3d(remaining), config)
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
    dist = np.abs(_plane_height(points, best))
    close = dist < config.plane_distance_threshold
    inl = _rows(points, np.flatnonzero(close) if subset is None else subset[close[subset]])
    if len(inl) > 20_000:
        inl = _rows(inl, rng.integers(0, len(inl), 20_000))
    if len(inl) >= 3:
        refined = _refine_plane(inl)
        if refined[2] >= cos_tilt:
            best = refined
    a, b, c, d = (float(x) for x in best)
    return a, b, c, d


def _oriented_box(
    points: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | None, trim: float = 0.0, trim_top: float = 0.0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(center, extents, rotation) of a yaw-only box: footprint rectangle in xy, z from table to top.

    With noisy depth: trim, the fraction of points ignored at each end of each horizontal box axis (the
    rectangle's yaw still comes from all points), trim_top the fraction ignored at the top, so that a
    few noisy points do not stretch the box; the bottom is then the table (not the lowest point)."""
    xy = points[:, :2].astype(np.float32)
    if len(points) >= 3:
        (cx, cy), (w, h), angle = cv2.minAreaRect(xy)
        yaw = np.deg2rad(angle)
        if h > w:  # x axis along the longer side
            w, h = h, w
            yaw += np.pi / 2
        yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
        if trim > 0 and len(points) >= 20:
            axes = np.array([[np.cos(yaw), np.sin(yaw)], [-np.sin(yaw), np.cos(yaw)]])
            rel = points[:, :2] - np.array([cx, cy])
            lo_hi = [np.quantile(rel @ a, [trim, 1.0 - trim]) for a in axes]
            mid = np.array([cx, cy]) + sum(0.5 * (lh[0] + lh[1]) * a for lh, a in zip(lo_hi, axes, strict=True))
            cx, cy = float(mid[0]), float(mid[1])
            w, h = float(lo_hi[0][1] - lo_hi[0][0]), float(lo_hi[1][1] - lo_hi[1][0])
            if h > w:  # still x along the longer side
                w, h = h, w
                yaw = (yaw + np.pi) % np.pi - np.pi / 2
    else:
        cx, cy = points[:, :2].mean(axis=0)
        w = h = 0.0
        yaw = 0.0
    top = float(np.quantile(points[:, 2], 1.0 - trim_top)) if trim_top > 0 and len(points) >= 20 else float(points[:, 2].max())
    if plane is not None and abs(plane[2]) > 1e-6:
        bottom = float(-(plane[0] * cx + plane[1] * cy + plane[3]) / plane[2])
        if trim <= 0 and trim_top <= 0:  # noisy points below the table are noise, not the object's bottom
            bottom = min(bottom, float(points[:, 2].min()))
    else:
        bottom = float(points[:, 2].min())
    center = np.array([cx, cy, 0.5 * (top + bottom)], dtype=np.float64)
    extents = np.array([max(w, 1e-4), max(h, 1e-4), max(top - bottom, 1e-4)], dtype=np.float64)
    return center, extents, rotation_about_z(float(yaw))


def _fixture_keep(
    pts: npt.NDArray[np.float64],
    config: ProposalConfig,
    flat_idx: npt.NDArray[np.int64] | None = None,
    frame: RGBDFrame | None = None,
    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] | None = None,
) -> npt.NDArray[np.bool_]:
    """Which points lie inside the workspace bounds and outside every fixture box (``boxes``, default
    ``config.exclude_boxes``).

    With the points' pixels (``flat_idx``) and their ``frame``, each box is tested only on the points
    whose pixels lie in the image rectangle its corners project to (a point inside a box projects
    inside the hull of its corners, so the result is the same); a box reaching behind the camera, or
    no frame, is tested on the points inside the union of all boxes' bounds, one coordinate column at
    a time (the robot's links are many boxes)."""
    keep = np.ones(len(pts), dtype=bool)
    boxes = config.exclude_boxes if boxes is None else boxes
    if config.workspace_min is not None:
        lo = config.workspace_min
        keep &= (pts[:, 0] >= lo[0]) & (pts[:, 1] >= lo[1]) & (pts[:, 2] >= lo[2])
    if config.workspace_max is not None:
        hi = config.workspace_max
        keep &= (pts[:, 0] <= hi[0]) & (pts[:, 1] <= hi[1]) & (pts[:, 2] <= hi[2])
    if not boxes:
        return keep
    brute: list[tuple[tuple[float, float, float], tuple[float, float, float]]] = []
    if frame is not None and flat_idx is not None:
        h, w = np.asarray(frame.depth).shape[:2]
        intr = frame.intrinsics
        world_to_cam = np.linalg.inv(np.asarray(frame.cam_to_world, dtype=np.float64))
        pix2pt = np.full(h * w, -1, dtype=np.int64)
        pix2pt[flat_idx] = np.arange(len(flat_idx))
        for lo_b, hi_b in boxes:
            corners = np.array([[x, y, z] for x in (lo_b[0], hi_b[0]) for y in (lo_b[1], hi_b[1]) for z in (lo_b[2], hi_b[2])])
            cc = corners @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
            if (cc[:, 2] <= 1e-3).any():
                brute.append((lo_b, hi_b))
                continue
            u = intr.fx * cc[:, 0] / cc[:, 2] + intr.cx
            v = intr.fy * cc[:, 1] / cc[:, 2] + intr.cy
            u0, u1 = max(0, int(np.floor(u.min())) - 1), min(w, int(np.ceil(u.max())) + 2)
            v0, v1 = max(0, int(np.floor(v.min())) - 1), min(h, int(np.ceil(v.max())) + 2)
            if u0 >= u1 or v0 >= v1:
                continue
            rect = (np.arange(v0, v1)[:, None] * w + np.arange(u0, u1)[None, :]).ravel()
            cand = pix2pt[rect]
            cand = cand[cand >= 0]
            if len(cand) == 0:
                continue
            c = _rows(pts, cand)
            inside = (
                (c[:, 0] >= lo_b[0]) & (c[:, 0] <= hi_b[0]) & (c[:, 1] >= lo_b[1]) & (c[:, 1] <= hi_b[1])
                & (c[:, 2] >= lo_b[2]) & (c[:, 2] <= hi_b[2])
            )
            keep[cand[inside]] = False
    else:
        brute = list(boxes)
    if brute:
        x, y, z = (np.ascontiguousarray(pts[:, k]) for k in range(3))
        lo_all = np.min([b[0] for b in brute], axis=0)
        hi_all = np.max([b[1] for b in brute], axis=0)
        near = np.flatnonzero(
            (x >= lo_all[0]) & (x <= hi_all[0]) & (y >= lo_all[1]) & (y <= hi_all[1]) & (z >= lo_all[2]) & (z <= hi_all[2])
        )
        xn, yn, zn = x[near], y[near], z[near]
        drop = np.zeros(len(near), dtype=bool)
        for lo_b, hi_b in brute:
            drop |= (xn >= lo_b[0]) & (xn <= hi_b[0]) & (yn >= lo_b[1]) & (yn <= hi_b[1]) & (zn >= lo_b[2]) & (zn <= hi_b[2])
        keep[near[drop]] = False
    return keep


def table_noise_sigma(height: npt.NDArray[np.float64], band: float = 0.02, max_points: int = 20_000) -> float:
    """Robust spread (1.4826 x MAD) of the heights of the table points (those within ``band`` of the
    fitted plane): the depth noise as the table shows it (0 for a noise-free render)."""
    near = height[np.abs(height) < band]
    if len(near) < 50:
        return 0.0
    if len(near) > max_points:
        near = near[:: len(near) // max_points + 1]
    med = float(np.median(near))
    return float(1.4826 * np.median(np.abs(near - med)))


def flying_pixels(depth: npt.NDArray[np.floating], jump: float) -> npt.NDArray[np.bool_]:
    """Valid pixels whose depth differs from the median of their 3x3 neighbourhood by more than
    ``jump``: mixed returns at depth edges (they float between the near and the far surface) and
    lone pixels among holes. Pixels with no depth count as far (+inf) in the median."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    filled = np.where(valid, d, np.float32(np.inf)).astype(np.float32)
    # OpenCV's float median is defined for 3x3 and 5x5; +inf sorts last, so holes pull the median up.
    med = cv2.medianBlur(np.ascontiguousarray(np.minimum(filled, np.float32(1e4))), 3)
    return valid & (np.abs(d - med) > jump)


def has_dropouts(depth: npt.NDArray[np.floating], min_pixels: int = 20) -> bool:
    """Whether the depth image has missing pixels among valid ones (at least ``min_pixels`` pixels
    with no depth whose four neighbours all have one): a structured-light sensor's dropouts, not the
    background beyond the table."""
    d = np.asarray(depth)
    valid = np.isfinite(d) & (d > 0)
    inner = ~valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1] & valid[1:-1, :-2] & valid[1:-1, 2:]
    return int(inner.sum()) >= min_pixels


def propose_objects(frame: RGBDFrame, config: ProposalConfig | None = None, rays: RayCache | None = None) -> ProposalSet:
    """Find the objects standing on the table in ``frame``. Never raises on empty/invalid depth.

    config: the knobs (default ``ProposalConfig()``). rays: a :class:`RayCache` to reuse the camera's
    per-pixel rays across calls (without one they are computed for this call).

    Noisy depth. A global depth scale error is undone before this, on the frame
    (:mod:`perception.depth_scale`, which the pipeline applies to what it observes). The table's
    height spread is measured in depth
    units (:func:`table_noise_sigma`: depth noise moves a point along its ray, so its height error is
    the ray's vertical component times the depth error). Above ``noise_floor`` the frame is noisy: the
    height margin grows to ``noise_margin_sigmas`` sigmas; only pixels near a core whose
    window-averaged height stands clear of the averaged noise count as above the table, and a cluster
    needs such a core or, if thin, a colour unlike the table around it (:func:`_drop_noise_clusters`:
    the noise field's bumps of the bare table go, hysteresis-style, while objects keep their
    full-resolution masks); an object's depth is averaged over its own pixels before its cloud and box
    are made (``object_smoothing``) and the box ignores its extreme points (``box_trim``). A frame with
    dropouts among its valid pixels (a structured-light sensor's) also loses its flying pixels
    (:func:`flying_pixels`), and pixels with no depth enclosed by a mask join it (``fill_holes``).
    A noise-free frame takes none of these steps and gives the same proposals as without them.
    """
    config = ProposalConfig() if config is None else config
    t0 = time.perf_counter()
    depth = np.asarray(frame.depth)
    h, w = depth.shape[:2]
    flat_all, pts_all = valid_points(frame, rays)
    keep = _fixture_keep(pts_all, config, flat_all, frame)
    kept = None if keep.all() else np.flatnonzero(keep)
    if (len(flat_all) if kept is None else len(kept)) < 3:
        return _empty_set()

    timings: dict[str, float] = {"points": (time.perf_counter() - t0) * 1e3}
    t1 = time.perf_counter()
    plane_t = find_table_plane(pts_all, config, kept)
    cam = np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3]
    flat_idx, pts = (flat_all, pts_all) if kept is None else (flat_all[kept], _rows(pts_all, kept))
    timings["plane"] = (time.perf_counter() - t1) * 1e3

    if plane_t is not None:
        plane = np.asarray(plane_t, dtype=np.float64)
        height = _plane_height(pts, plane)
    else:
        plane = None
        # No table: measure height from the lowest points (robust low percentile).
        height = pts[:, 2] - np.percentile(pts[:, 2], 1.0)
    sigma = 0.0
    if config.noise_adaptive and plane is not None:
        # Depth noise moves a point along its pixel's ray: its height changes by the ray's vertical
        # component times the depth error (``gain``, from about 0.6 at the far edge of the table to 1
        # near the camera here), so the noise is measured and thresholded in depth units.
        z = depth.ravel()[flat_idx].astype(np.float64)
        gain = np.abs(height - float(_plane_height(cam[None, :], plane)[0])) / np.maximum(z, 1e-6)
        step = max(1, len(height) // 40_000)  # the spread from a strided sample: 40k points suffice
        sigma = table_noise_sigma(height[::step] / np.maximum(gain[::step], 0.05))
    noisy = sigma > config.noise_floor
    # A sensor that mixes returns at depth edges (flying pixels) also drops pixels there: its frames
    # have holes among valid pixels, noise-free renders do not.
    dropouts = config.noise_adaptive and has_dropouts(depth)
    cfg = config
    above_margin: float | npt.NDArray[np.float64] = config.above_plane_margin
    if dropouts:
        t_n = time.perf_counter()
        # Flying pixels get no height: neither object nor table (cheaper than dropping their points).
        fly = flying_pixels(depth, max(config.flying_jump, 4.0 * sigma)).ravel()[flat_idx]
        if fly.any():
            height = height.copy()
            height[fly] = np.nan
        timings["flying"] = (time.perf_counter() - t_n) * 1e3
    if noisy:
        t_n = time.perf_counter()
        height_d = height / np.maximum(gain, 0.05)
        above_margin = np.maximum(config.above_plane_margin, config.noise_margin_sigmas * sigma * gain)
        mean_d = _window_mean(height_d, flat_idx, (h, w), config.core_window)
        table_d = np.abs(height_d) < 3.0 * sigma
        sampled = mean_d[::step][table_d[::step]]
        sigma_mean = table_noise_sigma(sampled) if len(sampled) >= 50 else sigma
        core = (
            max(config.above_plane_margin, config.core_sigmas * sigma_mean),
            max(config.above_plane_margin, 0.5 * config.core_sigmas * sigma_mean),
        )
        timings["noise"] = (time.perf_counter() - t_n) * 1e3
    cols = _rows(np.asarray(frame.rgb, dtype=np.uint8).reshape(-1, 3), flat_idx)

    # Scene subsample for display (labels filled in at the end).
    if len(pts) > config.max_scene_points:
        # Evenly spaced in image order: as uniform over the scene as a random draw, without permuting
        # every point (n > max, so the step exceeds 1 and no index repeats).
        scene_sel = np.linspace(0, len(pts) - 1, config.max_scene_points).astype(np.int64)
    else:
        scene_sel = np.arange(len(pts))

    above = (height > above_margin) & (height < cfg.max_object_height)
    if noisy:
        # Hysteresis: a pixel above the margin counts only within a few pixels of one whose
        # window-averaged height clears the lenient core threshold (most bumps of the noise go here,
        # before clustering; see _drop_noise_clusters for the rest).
        seed = np.zeros(h * w, np.uint8)
        seed[flat_idx[(mean_d > core[1]) | (height_d > config.core_sigmas * sigma)]] = 1  # thin objects: raw
        near_seed = cv2.dilate(seed.reshape(h, w), np.ones((7, 7), np.uint8)).ravel() > 0
        above &= near_seed[flat_idx]
    above_idx = np.flatnonzero(above)
    labels_full = np.full(len(pts), -1, dtype=np.int64)
    proposals: list[ObjectProposal] = []

    if len(above_idx) >= cfg.min_object_points:
        t2 = time.perf_counter()
        above_pts = _rows(pts, above_idx)
        down_obj, voxel_of = _voxelise(above_pts, cfg.voxel_size)
        if len(down_obj) >= cfg.dbscan_min_points:
            vlabels = np.asarray(
                _to_o3d(down_obj).cluster_dbscan(
                    eps=cfg.dbscan_eps, min_points=cfg.dbscan_min_points, print_progress=False
                ),
                dtype=np.int64,
            )
        else:
            vlabels = np.full(len(down_obj), -1, np.int64)
        if len(vlabels) and vlabels.max() >= 0:
            counts = np.bincount(vlabels[vlabels >= 0])
            good = counts >= cfg.min_object_points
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
                dist, nn = tree.query(above_pts[loose], k=1, distance_upper_bound=cfg.assign_max_distance)
                ok = np.isfinite(dist)
                point_labels[loose[ok]] = vlabels[keep][np.asarray(nn)[ok]]
            labels_full[above_idx] = point_labels
            if noisy:
                _drop_noise_clusters(
                    height_d, mean_d, core, table_d, flat_idx, labels_full, np.asarray(frame.rgb), (h, w), sigma, cfg
                )
            if cfg.grow_xy_radius > 0:
                _grow_into_band(pts, height, flat_idx, labels_full, (h, w), cfg)
            timings["assign"] = (time.perf_counter() - t3) * 1e3
            if cfg.merge_fragments:
                t_m = time.perf_counter()
                _merge_fragments(pts, cols, labels_full, cfg)
                timings["merge"] = (time.perf_counter() - t_m) * 1e3
            if cfg.split_touching:
                t4 = time.perf_counter()
                _split_touching(frame, flat_idx, pts, labels_full, (h, w), cfg, depth, noisy)
                timings["split"] = (time.perf_counter() - t4) * 1e3
            t5 = time.perf_counter()
            if noisy and cfg.object_smoothing > 1:
                _smooth_object_depth(depth, flat_idx, pts, labels_full, cam, (h, w), cfg)
                timings["smooth"] = (time.perf_counter() - t5) * 1e3
                t5 = time.perf_counter()
            proposals, labels_full = _build_proposals(
                frame, flat_idx, pts, cols, labels_full, plane, (h, w), cfg,
                holes=~(np.isfinite(depth) & (depth > 0)) if (dropouts and cfg.fill_holes) else None,
                trim=(cfg.box_trim, cfg.box_trim_top) if (noisy or dropouts) else (0.0, 0.0),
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
        noise_sigma=float(sigma),
    )


def _members(idx: npt.NDArray[np.int64], labels: npt.NDArray[np.int64]) -> dict[int, npt.NDArray[np.int64]]:
    """label -> the entries of ``idx`` with that label (one stable sort, not a scan per label)."""
    order = np.argsort(labels, kind="stable")
    labs, starts = np.unique(labels[order], return_index=True)
    bounds = [*starts.tolist(), len(order)]
    return {int(lab): idx[order[bounds[i]:bounds[i + 1]]] for i, lab in enumerate(labs)}


def _window_mean(
    values: npt.NDArray[np.float64], flat_idx: npt.NDArray[np.int64], shape: tuple[int, int], window: int
) -> npt.NDArray[np.float64]:
    """Per point, the mean of ``values`` (one per point, at pixel ``flat_idx``) over the valid pixels of
    the ``window`` x ``window`` window around it (values clipped to [-5 cm, 10 cm])."""
    h, w = shape
    k = max(3, int(window) | 1)
    hmap = np.zeros(h * w, np.float32)
    wmap = np.zeros(h * w, np.float32)
    ok = np.isfinite(values)  # flying pixels carry no height
    if ok.all():
        hmap[flat_idx] = np.clip(values, -0.05, 0.1)
        wmap[flat_idx] = 1.0
    else:
        hmap[flat_idx[ok]] = np.clip(values[ok], -0.05, 0.1)
        wmap[flat_idx[ok]] = 1.0
    num = cv2.blur(hmap.reshape(h, w), (k, k), borderType=cv2.BORDER_REFLECT_101)
    den = cv2.blur(wmap.reshape(h, w), (k, k), borderType=cv2.BORDER_REFLECT_101)
    return (num / np.maximum(den, 1e-6)).ravel()[flat_idx].astype(np.float64)


def _drop_noise_clusters(
    height: npt.NDArray[np.float64],
    mean: npt.NDArray[np.float64],
    core: tuple[float, float],
    near_table: npt.NDArray[np.bool_],
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    rgb: npt.NDArray[np.uint8],
    shape: tuple[int, int],
    sigma: float,
    config: ProposalConfig,
) -> None:
    """Unlabel (in place) the clusters that are bumps of the depth noise on bare table.

    ``height``: each point's height in depth units (see :func:`propose_objects`), ``mean`` its
    ``core_window`` average (:func:`_window_mean`), ``near_table`` whether it lies within 3 sigmas of
    the table, ``core`` the (strict, lenient) thresholds on the average:
    ``core_sigmas`` and half that many sigmas of the averaged table noise. The noise field lifts
    patches of bare table above any per-pixel margin (its tails reach 4 sigma), but a patch is a few
    coarse cells wide, so the height averaged over a ``core_window`` window pulls it back towards the
    table, while an object's averaged height stays near its real height; and depth noise does not
    change the image, so a bump looks exactly like the table around it. A cluster stays when it holds
    ``core_min_pixels`` pixels whose averaged height clears ``core_sigmas`` sigmas of the averaged
    table noise (measured on the table like the raw one), or, for thin objects, half that (or a median
    raw height above ``core_sigmas`` sigmas) when its colour differs from the table's around it by
    more than ``core_contrast``."""
    h, w = shape
    strict, lenient = core
    lab_idx = np.flatnonzero(labels_full >= 0)
    if len(lab_idx) == 0:
        return
    table = near_table & (labels_full < 0)
    n_labels = int(labels_full.max()) + 1
    lab_of, mean_of = labels_full[lab_idx], mean[lab_idx]
    strong = np.bincount(lab_of[mean_of > strict], minlength=n_labels)
    fair = np.bincount(lab_of[mean_of > lenient], minlength=n_labels)
    rgb_flat = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
    unlabeled_table = np.zeros(h * w, dtype=bool)
    unlabeled_table[flat_idx[table]] = True
    drop: list[int] = []
    members = _members(lab_idx, lab_of)
    for lab_id, idx in members.items():
        if strong[lab_id] >= config.core_min_pixels:
            continue
        # A thin object (a stick, a domino) has too few pixels whose window holds enough of it, but
        # stands clearly above the table pixel by pixel.
        thin = float(np.nanmedian(height[idx])) > config.core_sigmas * sigma if len(idx) else False
        if fair[lab_id] < config.core_min_pixels and not thin:
            drop.append(int(lab_id))
            continue
        # Thin candidate: keep it only if it does not look like the table around it.
        pix = flat_idx[idx]
        # Per pixel, the distance to the nearest colour of the table around it (the table's shading
        # varies across the image, so no single table colour): a bump's pixels all have a twin.
        around = _table_colours_around(pix, rgb_flat.reshape(h, w, 3), unlabeled_table.reshape(h, w))
        if around is None:
            continue
        gap, _ = KDTree(around).query(rgb_flat[pix].astype(np.float64), k=1)
        if float(np.median(gap)) < config.core_contrast:
            drop.append(int(lab_id))
    _prune_table_pixels(height, mean, flat_idx, labels_full, members, rgb_flat, unlabeled_table, (h, w), sigma, strict, drop, config)
    if drop:
        labels_full[np.isin(labels_full, drop)] = -1


def _table_colours_around(
    pix: npt.NDArray[np.int64], rgb_img: npt.NDArray[np.uint8], table_img: npt.NDArray[np.bool_], pad: int = 10, gap: int = 4
) -> npt.NDArray[np.float64] | None:
    """Colours of the table pixels around a cluster's pixels (flat indices ``pix``): within ``pad``
    pixels of its box but at least ``gap`` pixels from the cluster itself (its own edge pixels that
    fell below the margin are not table). None when fewer than 20."""
    h, w = table_img.shape
    vv, uu = np.divmod(pix, w)
    v0, v1 = max(0, int(vv.min()) - pad), min(h, int(vv.max()) + pad + 1)
    u0, u1 = max(0, int(uu.min()) - pad), min(w, int(uu.max()) + pad + 1)
    own = np.zeros((v1 - v0, u1 - u0), np.uint8)
    own[vv - v0, uu - u0] = 1
    near = cv2.dilate(own, np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)) > 0
    ring = table_img[v0:v1, u0:u1] & ~near
    if ring.sum() < 20:
        return None
    return rgb_img[v0:v1, u0:u1][ring].astype(np.float64)


def _prune_table_pixels(
    height: npt.NDArray[np.float64],
    mean: npt.NDArray[np.float64],
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    members: dict[int, npt.NDArray[np.int64]],
    rgb_flat: npt.NDArray[np.uint8],
    table_pixels: npt.NDArray[np.bool_],
    shape: tuple[int, int],
    sigma: float,
    strict: float,
    dropped: list[int],
    config: ProposalConfig,
) -> None:
    """Unlabel (in place) the pixels of a kept cluster that are a bump of the noise stuck to it: the
    table's colour (within ``core_contrast`` of the table around the cluster) and no height evidence
    (below ``core_sigmas`` noise sigmas, raw and window-averaged). An object's own pixels have one or
    the other; only a table-coloured object's lowest band can lose pixels."""
    h, w = shape
    rgb_img = rgb_flat.reshape(h, w, 3)
    table_img = table_pixels.reshape(h, w)
    for lab, sel in members.items():
        if lab in dropped:
            continue
        cand = sel[(height[sel] < config.core_sigmas * sigma) & (mean[sel] < strict)]
        if len(cand) < 3:
            continue
        around = _table_colours_around(flat_idx[sel], rgb_img, table_img)
        if around is None:
            continue
        gap, _ = KDTree(around).query(rgb_flat[flat_idx[cand]].astype(np.float64), k=1)
        labels_full[cand[gap < config.core_contrast]] = -1


def _smooth_object_depth(
    depth: npt.NDArray[np.floating],
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    labels_full: npt.NDArray[np.int64],
    cam: npt.NDArray[np.float64],
    shape: tuple[int, int],
    config: ProposalConfig,
) -> None:
    """Noisy frames: move (in place) each object point along its ray to the mean depth of its
    object's pixels in an ``object_smoothing`` window (the object's own pixels only, so the table
    around it does not bleed in); a pixel that differs from that mean by more than 1.5 cm (a real
    edge inside the object, e.g. a mug's rim over its inside) keeps its depth. (A local plane fit
    instead of the mean, unbiased at the mask's edges, measured no better on the boxes and cost 4x.)"""
    h, w = shape
    k = max(3, int(config.object_smoothing) | 1)
    pad = k // 2 + 1
    z_all = np.asarray(depth, dtype=np.float32)
    for lab in _present(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        vv, uu = np.divmod(flat_idx[sel], w)
        v0, v1 = max(0, int(vv.min()) - pad), min(h, int(vv.max()) + pad + 1)
        u0, u1 = max(0, int(uu.min()) - pad), min(w, int(uu.max()) + pad + 1)
        m = np.zeros((v1 - v0, u1 - u0), np.float64)
        m[vv - v0, uu - u0] = 1.0
        z = np.where(m > 0, z_all[v0:v1, u0:u1], 0.0).astype(np.float64)
        z_p = z[vv - v0, uu - u0]
        num = cv2.blur(z, (k, k), borderType=cv2.BORDER_CONSTANT)
        den = cv2.blur(m, (k, k), borderType=cv2.BORDER_CONSTANT)
        z_s = (num / np.maximum(den, 1e-9))[vv - v0, uu - u0]
        ok = (np.abs(z_s - z_p) < 0.015) & (z_p > 0)
        factor = np.where(ok, z_s / np.maximum(z_p, 1e-6), 1.0)
        pts[sel] = (pts[sel] - cam) * factor[:, None] + cam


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
    depth: npt.NDArray[np.floating] | None = None,
    noisy: bool = False,
) -> None:
    """Split (in place) clusters that hold several touching objects.

    DBSCAN joins objects that touch. Inside each cluster's image mask, pixels next to a depth
    discontinuity or a chromaticity edge are marked; the connected parts of what is left that hold at
    least ``split_min_fraction`` of the cluster become separate objects, and every pixel of the
    cluster joins the part whose 3D points are nearest. Chromaticity (colour with brightness divided
    out) changes between two differently coloured objects but not across the shaded faces of one;
    depth jumps where one object stands in front of another, but also inside one object (a mug's
    inside seen past its rim), so parts whose median chromaticities agree are merged again and parts
    too dark to have a colour join the largest part, unless they stand apart in the horizontal plane
    (``split_same_colour``). Objects of one colour that touch without a depth jump (a cube against a
    taller box behind it) meet at a concave crease, marked too (:func:`concave_creases`; noise-free
    frames only: noisy normals crease everywhere). Limitation: a same-coloured object stacked on a
    larger one, and black objects, stay one proposal.
    """
    _, w = shape
    cam = np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3]
    next_label = int(labels_full.max()) + 1
    depth_full = np.asarray(frame.depth if depth is None else depth)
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
        if config.split_concave_deg > 0 and not noisy:
            cloud = np.full((hh, ww, 3), np.nan)
            cloud[vv - v0, uu - u0] = pts[sel]
            edge |= concave_creases(cloud, cam, config.split_concave_deg)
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
        comp_of_sel = comp[vv - v0, uu - u0]
        part_xy = {c: pts[sel[comp_of_sel == c], :2] for c in seeds} if config.split_same_colour else {}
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
                    # Same colour: one object when the part stands over the group's footprint (a mug's
                    # inside, a duck's head); beside it, behind or in front of it, another object.
                    if config.split_same_colour and ref is not None:
                        group_xy = np.concatenate([part_xy[seeds[j]] for j in g])
                        if _footprint_overlap(part_xy[seeds[k]], group_xy) < config.same_colour_overlap:
                            continue
                    g.append(k)
                    break
            else:
                groups.append([k])
        if len(groups) < 2:
            continue
        group_of = {seeds[k]: gi for gi, g in enumerate(groups) for k in g}
        # Each cluster pixel joins the seed part with the nearest 3D point.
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


def concave_creases(cloud: npt.NDArray[np.float64], camera: npt.NDArray[np.float64], angle_deg: float, step: int = 2) -> npt.NDArray[np.bool_]:
    """Pixels of a (H, W, 3) world point image (NaN: not the object) on a concave crease: neighbours
    ``step`` pixels apart whose surface normals (from central differences, facing the camera) differ by
    more than ``angle_deg`` and turn towards each other, (n_q - n_p) . (x_q - x_p) < 0, as where a cube
    meets the box it is pushed against. A box's own edges are convex and are not marked."""
    h, w = cloud.shape[:2]
    out = np.zeros((h, w), dtype=bool)
    s = int(step)
    if h <= 2 * s or w <= 2 * s:
        return out
    du = np.full_like(cloud, np.nan)
    dv = np.full_like(cloud, np.nan)
    du[:, s:-s] = cloud[:, 2 * s :] - cloud[:, : -2 * s]
    dv[s:-s, :] = cloud[2 * s :, :] - cloud[: -2 * s, :]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        facing = np.sum(n * (camera - cloud), axis=-1) < 0
    n[facing] *= -1.0
    cos_max = np.cos(np.deg2rad(angle_deg))
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            if axis == 0:
                na, nb, xa, xb = n[s:], n[:-s], cloud[s:], cloud[:-s]
            else:
                na, nb, xa, xb = n[:, s:], n[:, :-s], cloud[:, s:], cloud[:, :-s]
            cos = np.sum(na * nb, axis=-1)
            turn = np.sum((na - nb) * (xa - xb), axis=-1)
            crease = np.nan_to_num((cos < cos_max) & (turn < 0), nan=False).astype(bool)
            if axis == 0:
                out[s:] |= crease
                out[:-s] |= crease
            else:
                out[:, s:] |= crease
                out[:, :-s] |= crease
    return out


def _footprint_overlap(
    part: npt.NDArray[np.float64], group: npt.NDArray[np.float64], cell: float = 0.0025
) -> float:
    """The fraction of ``part``'s points (xy, metres) that lie inside the convex hull of ``group``'s
    points (xy), on a ``cell`` grid: 1 for a mug's inside seen past its rim, near 0 for an object
    beside, behind or in front of another."""
    if len(part) == 0 or len(group) < 3:
        return 0.0
    lo = np.minimum(part.min(axis=0), group.min(axis=0))
    hi = np.maximum(part.max(axis=0), group.max(axis=0))
    dims = np.ceil((hi - lo) / cell).astype(np.int64) + 2
    if dims.max() > 2000:
        return 0.0
    grid = np.zeros((int(dims[1]), int(dims[0])), np.uint8)
    gi = np.floor((group - lo) / cell).astype(np.int32)
    hull = cv2.convexHull(gi.reshape(-1, 1, 2))
    cv2.fillConvexPoly(grid, hull, 1)
    pi = np.floor((part - lo) / cell).astype(np.int64)
    return float(grid[pi[:, 1], pi[:, 0]].mean())


def _build_proposals(
    frame: RGBDFrame,
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    cols: npt.NDArray[np.uint8],
    labels_full: npt.NDArray[np.int64],
    plane: npt.NDArray[np.float64] | None,
    shape: tuple[int, int],
    config: ProposalConfig,
    holes: npt.NDArray[np.bool_] | None = None,
    trim: tuple[float, float] = (0.0, 0.0),
) -> tuple[list[ObjectProposal], npt.NDArray[np.int64]]:
    """Per-cluster masks, boxes and clouds; ids renumbered 0.. left to right in the image.

    holes: pixels with no depth; those a mask encloses (its 5x5 closing) join it (first come first
    served), the points and boxes stay those of the pixels with depth. trim: (trim, trim_top) of
    :func:`_oriented_box`."""
    h, w = shape
    claimed = np.zeros((h, w), dtype=bool) if holes is not None else None
    candidates = []
    for lab in _present(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        if len(sel) < config.min_object_pixels:
            continue
        opts = _rows(pts, sel)
        center, extents, rot = _oriented_box(opts, plane, *trim)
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
        x0, y0, x1, y1 = max(0, box[0] - 2), max(0, box[1] - 2), min(w, box[2] + 2), min(h, box[3] + 2)
        if holes is not None and claimed is not None and holes[y0:y1, x0:x1].any():
            sub = mask[y0:y1, x0:x1].astype(np.uint8)
            closed = cv2.morphologyEx(sub, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)) > 0
            add = closed & holes[y0:y1, x0:x1] & ~claimed[y0:y1, x0:x1]
            mask[y0:y1, x0:x1] |= add
        if claimed is not None:
            claimed[y0:y1, x0:x1] |= mask[y0:y1, x0:x1]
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
