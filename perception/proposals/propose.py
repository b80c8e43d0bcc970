"""Class-agnostic object proposals from one RGB-D frame (geometry only, no naming): the sequence of steps.

Method: back-project the depth image to world points (:mod:`.points`, through per-pixel rays a
:class:`~perception.proposals.points.RayCache` keeps per camera) and mask the fixtures out
(:mod:`.fixtures`); find the table with RANSAC (:mod:`.plane`: the highest large plane whose normal is
near world +Z); keep the points above it by a margin; cluster a voxel-downsampled copy with DBSCAN and
give every point above the table the label of its voxel or of the nearest clustered voxel
(:mod:`.clusters`), so each proposal's mask follows the object's true pixels; merge fragments
(:mod:`.merge`) and split touching objects (:mod:`.split`); then, from each mask, the 2D box, the object
cloud and colours and an oriented 3D box (:mod:`.build`: yaw from the minimum-area rectangle of the
footprint, z from the table up to the top point). Noisy frames take extra steps (:mod:`.noise`,
:mod:`.noise_clusters`), listed in :func:`propose_objects`.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from core.frames import RGBDFrame
from perception.proposals.arrays import take_rows
from perception.proposals.build import build_proposals
from perception.proposals.clusters import cluster_voxels, grow_into_band, label_points
from perception.proposals.config import ProposalConfig
from perception.proposals.fixtures import points_outside_fixtures
from perception.proposals.merge import merge_fragments
from perception.proposals.noise import (
    NoiseEvidence,
    has_dropouts,
    measure_table_noise,
    near_core,
    noise_evidence,
    smooth_object_depth,
    without_flying_pixels,
)
from perception.proposals.noise_clusters import drop_noise_clusters
from perception.proposals.plane import find_table_plane, plane_height
from perception.proposals.points import RayCache, valid_points
from perception.proposals.result import ProposalSet, display_subsample, empty_proposal_set
from perception.proposals.scale import for_sampling, pixel_areas
from perception.proposals.split import split_touching

NO_TABLE_FLOOR_PERCENTILE = 1.0
"""Without a table, heights are measured from this (robust, low) percentile of the points' z."""


class _StepTimer:
    """Wall-clock milliseconds per named step of one call, in the order the steps end."""

    def __init__(self) -> None:
        self.start = time.perf_counter()
        self.ms: dict[str, float] = {}

    def mark(self, name: str) -> None:
        """Record ``name`` as the time since the call started."""
        self.ms[name] = (time.perf_counter() - self.start) * 1e3

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        """Record ``name`` as the time the ``with`` block takes."""
        begin = time.perf_counter()
        yield
        self.ms[name] = (time.perf_counter() - begin) * 1e3


@dataclass(frozen=True)
class _FrameCloud:
    """The frame's points that take part (valid depth, outside the fixtures), in image order.

    flat_idx: each point's flat pixel index. points: (N, 3) world points (the smoothing step moves
    them in place). colors: (N, 3) their RGB. camera: the camera centre in the world.
    """

    frame: RGBDFrame
    depth: npt.NDArray[np.floating]
    shape: tuple[int, int]
    flat_idx: npt.NDArray[np.int64]
    points: npt.NDArray[np.float64]
    colors: npt.NDArray[np.uint8]
    camera: npt.NDArray[np.float64]


def propose_objects(frame: RGBDFrame, config: ProposalConfig | None = None, rays: RayCache | None = None) -> ProposalSet:
    """Find the objects standing on the table in ``frame``. Never raises on empty/invalid depth.

    config: the knobs (default ``ProposalConfig()``). rays: a :class:`RayCache` to reuse the camera's
    per-pixel rays across calls (without one they are computed for this call).

    Noisy depth. A global depth scale error is undone before this, on the frame
    (:mod:`perception.depth_scale`, which the pipeline applies to what it observes). The table's
    height spread is measured in depth units (:func:`~perception.proposals.noise.table_noise_sigma`;
    see :mod:`perception.proposals.noise`). Above ``noise_floor`` the frame is noisy: the height margin
    grows to ``noise_margin_sigmas`` sigmas; only pixels near a core whose window-averaged height
    stands clear of the averaged noise count as above the table, and a cluster needs such a core or,
    if thin, a colour unlike the table around it
    (:func:`~perception.proposals.noise_clusters.drop_noise_clusters`: the noise field's bumps of the
    bare table go, hysteresis-style, while objects keep their full-resolution masks); an object's
    depth is averaged over its own pixels before its cloud and box are made (``object_smoothing``) and
    the box ignores its extreme points (``box_trim``). A frame with dropouts among its valid pixels (a
    structured-light sensor's) also loses its flying pixels
    (:func:`~perception.proposals.noise.flying_pixels`), and pixels with no depth enclosed by a mask
    join it (``fill_holes``). A noise-free frame takes none of these steps and gives the same
    proposals as without them.
    """
    config = ProposalConfig() if config is None else config
    timer = _StepTimer()
    depth = np.asarray(frame.depth)
    h, w = depth.shape[:2]
    flat_all, pts_all = valid_points(frame, rays)
    keep = points_outside_fixtures(pts_all, config, flat_all, frame)
    kept = None if keep.all() else np.flatnonzero(keep)
    if (len(flat_all) if kept is None else len(kept)) < 3:
        return empty_proposal_set()
    timer.mark("points")

    with timer.step("plane"):
        table_plane = find_table_plane(pts_all, config, kept)
        flat_idx, pts = (flat_all, pts_all) if kept is None else (flat_all[kept], take_rows(pts_all, kept))
    cloud = _FrameCloud(
        frame=frame,
        depth=depth,
        shape=(h, w),
        flat_idx=flat_idx,
        points=pts,
        colors=take_rows(np.asarray(frame.rgb, dtype=np.uint8).reshape(-1, 3), flat_idx),
        camera=np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3],
    )
    plane = None if table_plane is None else np.asarray(table_plane, dtype=np.float64)
    height = _height_above_table(pts, plane)

    noise = (
        measure_table_noise(depth, flat_idx, height, plane, cloud.camera, config)
        if config.noise_adaptive and plane is not None
        else None
    )
    sigma = 0.0 if noise is None else noise.sigma
    dropouts = config.noise_adaptive and has_dropouts(depth)
    if dropouts:
        with timer.step("flying"):
            height = without_flying_pixels(height, depth, flat_idx, sigma, config)
    evidence: NoiseEvidence | None = None
    if noise is not None and sigma > config.noise_floor:
        with timer.step("noise"):
            evidence = noise_evidence(height, flat_idx, cloud.shape, noise, config)

    scene_sel = display_subsample(len(pts), config.max_scene_points)
    above_idx = _points_above_table(height, evidence, cloud, config)
    labels = _cluster_objects(cloud, height, above_idx, evidence, config, timer)
    proposals: list[ObjectProposal] = []
    if labels is None:
        labels = np.full(len(pts), -1, dtype=np.int64)
    else:
        proposals, labels = _make_proposals(cloud, labels, plane, evidence is not None, dropouts, config, timer)

    table_rgb = _table_colour(cloud.colors, height, plane, max(config.above_plane_margin, 2.0 * sigma))
    timer.mark("total")
    return ProposalSet(
        proposals=proposals,
        scene_points=take_rows(cloud.points, scene_sel),
        scene_colors=take_rows(cloud.colors, scene_sel),
        scene_segment=labels[scene_sel].astype(np.int32),
        table_plane=table_plane,
        timings_ms=timer.ms,
        noise_sigma=float(sigma),
        table_rgb=table_rgb,
    )


TABLE_COLOUR_SAMPLES = 20_000
"""The table's colour is the median of at most this many of its pixels (an even stride over them)."""


def _table_colour(
    colors: npt.NDArray[np.uint8], height: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | None, band: float
) -> tuple[float, float, float] | None:
    """The median (r, g, b) of the pixels on the table plane (within ``band`` of it), or None without a
    table: the support surface is the one large surface every frame shows, so its colour is what the
    camera's exposure and white balance are read from (:mod:`perception.white_balance`)."""
    if plane is None:
        return None
    on_table = np.flatnonzero(np.abs(height) < band)
    if len(on_table) == 0:
        return None
    on_table = on_table[:: max(1, len(on_table) // TABLE_COLOUR_SAMPLES)]
    r, g, b = (float(v) for v in np.median(colors[on_table].astype(np.float64), axis=0))
    return (r, g, b)


def _height_above_table(pts: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | None) -> npt.NDArray[np.float64]:
    """Each point's height above the table plane; without a table, above the lowest points."""
    if plane is not None:
        return plane_height(pts, plane)
    return pts[:, 2] - np.percentile(pts[:, 2], NO_TABLE_FLOOR_PERCENTILE)


def _points_above_table(
    height: npt.NDArray[np.float64], evidence: NoiseEvidence | None, cloud: _FrameCloud, config: ProposalConfig
) -> npt.NDArray[np.int64]:
    """Indices of the points that may belong to an object: above the margin (``above_plane_margin``,
    or the noise margin on noisy frames) and below ``max_object_height``; on noisy frames also near a
    core (:func:`~perception.proposals.noise.near_core`)."""
    margin = config.above_plane_margin if evidence is None else evidence.margin
    above = (height > margin) & (height < config.max_object_height)
    if evidence is not None:
        above &= near_core(evidence, cloud.flat_idx, cloud.shape, config)
    return np.flatnonzero(above)


def _cluster_objects(
    cloud: _FrameCloud,
    height: npt.NDArray[np.float64],
    above_idx: npt.NDArray[np.int64],
    evidence: NoiseEvidence | None,
    config: ProposalConfig,
    timer: _StepTimer,
) -> npt.NDArray[np.int64] | None:
    """Per point, its object's label (-1: none): clusters of the points above the table, noise bumps
    dropped, grown into the margin band, fragments merged, touching objects split. None when nothing
    clusters."""
    if len(above_idx) < config.min_object_points:
        return None
    k = cloud.frame.intrinsics
    sampled = for_sampling(config, cloud.depth.ravel()[cloud.flat_idx[above_idx]], k.fx, k.fy)
    with timer.step("cluster"):
        clusters = cluster_voxels(take_rows(cloud.points, above_idx), sampled)
    if not clusters.any():
        return None
    labels = np.full(len(cloud.points), -1, dtype=np.int64)
    with timer.step("assign"):
        labels[above_idx] = label_points(clusters, sampled.assign_max_distance)
        if evidence is not None:
            drop_noise_clusters(evidence, cloud.flat_idx, labels, np.asarray(cloud.frame.rgb), cloud.shape, config)
        if config.grow_xy_radius > 0:
            grow_into_band(cloud.points, height, cloud.flat_idx, labels, cloud.shape, config,
                           0.0 if evidence is None else evidence.sigma)
    if config.merge_fragments:
        with timer.step("merge"):
            merge_fragments(cloud.points, cloud.colors, labels, config)
    if config.split_touching:
        with timer.step("split"):
            split_touching(
                cloud.frame, cloud.flat_idx, cloud.points, labels, cloud.shape, config, cloud.depth, evidence is not None,
                areas=_pixel_areas(cloud),
            )
    return labels


def _pixel_areas(cloud: _FrameCloud) -> npt.NDArray[np.float64]:
    """Each point's pixel footprint (m^2) at its depth (:func:`~perception.proposals.scale.pixel_areas`)."""
    k = cloud.frame.intrinsics
    return pixel_areas(cloud.depth.ravel()[cloud.flat_idx], k.fx, k.fy)


def _make_proposals(
    cloud: _FrameCloud,
    labels: npt.NDArray[np.int64],
    plane: npt.NDArray[np.float64] | None,
    noisy: bool,
    dropouts: bool,
    config: ProposalConfig,
    timer: _StepTimer,
) -> tuple[list[ObjectProposal], npt.NDArray[np.int64]]:
    """The proposals of the labelled points and the labels renumbered to their ids; noisy frames'
    objects are smoothed first and their boxes trimmed, frames with dropouts get their masks' holes
    filled."""
    if noisy and config.object_smoothing > 1:
        with timer.step("smooth"):
            smooth_object_depth(cloud.depth, cloud.flat_idx, cloud.points, labels, cloud.camera, cloud.shape, config)
    depth = cloud.depth
    with timer.step("build"):
        return build_proposals(
            cloud.flat_idx,
            cloud.points,
            cloud.colors,
            labels,
            plane,
            cloud.shape,
            config,
            _pixel_areas(cloud),
            holes=~(np.isfinite(depth) & (depth > 0)) if (dropouts and config.fill_holes) else None,
            trim=(config.box_trim, config.box_trim_top) if (noisy or dropouts) else (0.0, 0.0),
        )
