"""From labelled points to :class:`~core.detection.ObjectProposal`\\ s: each object's mask (holes
filled on frames with dropouts), 2D box, cloud and colours, and its yaw-only oriented 3D box."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from core.geometry import rotation_about_z
from perception.proposals.arrays import present_labels, take_rows
from perception.proposals.config import ProposalConfig
from perception.proposals.scale import covers_min_area

TRIM_MIN_POINTS = 20
"""Boxes of fewer points than this are never trimmed (a quantile of a handful of points is one of them)."""


def oriented_box(
    points: npt.NDArray[np.float64], plane: npt.NDArray[np.float64] | None, trim: float = 0.0, trim_top: float = 0.0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(center, extents, rotation) of a yaw-only box: footprint rectangle in xy, z from table to top.

    The yaw is the minimum-area rectangle's, with the box's x axis along the longer side. With noisy
    depth: trim, the fraction of points ignored at each end of each horizontal box axis (the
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
        if trim > 0 and len(points) >= TRIM_MIN_POINTS:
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
    if trim_top > 0 and len(points) >= TRIM_MIN_POINTS:
        top = float(np.quantile(points[:, 2], 1.0 - trim_top))
    else:
        top = float(points[:, 2].max())
    if plane is not None and abs(plane[2]) > 1e-6:
        bottom = float(-(plane[0] * cx + plane[1] * cy + plane[3]) / plane[2])
        if trim <= 0 and trim_top <= 0:  # noisy points below the table are noise, not the object's bottom
            bottom = min(bottom, float(points[:, 2].min()))
    else:
        bottom = float(points[:, 2].min())
    center = np.array([cx, cy, 0.5 * (top + bottom)], dtype=np.float64)
    extents = np.array([max(w, 1e-4), max(h, 1e-4), max(top - bottom, 1e-4)], dtype=np.float64)
    return center, extents, rotation_about_z(float(yaw))


def build_proposals(
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    cols: npt.NDArray[np.uint8],
    labels_full: npt.NDArray[np.int64],
    plane: npt.NDArray[np.float64] | None,
    shape: tuple[int, int],
    config: ProposalConfig,
    areas: npt.NDArray[np.float64],
    holes: npt.NDArray[np.bool_] | None = None,
    trim: tuple[float, float] = (0.0, 0.0),
) -> tuple[list[ObjectProposal], npt.NDArray[np.int64]]:
    """Per-cluster masks, boxes and clouds; ids renumbered 0.. left to right in the image. Returns the
    proposals and the points' labels renumbered to their ids (-1 for clusters that are no object).

    Clusters whose pixels cover less than ``min_object_area`` (``areas``: each point's pixel footprint,
    :func:`~perception.proposals.scale.pixel_areas`) or number fewer than ``min_object_pixels``, or wider
    than ``max_object_extent``, are not objects. holes: pixels with no depth; those a mask encloses (its 5x5 closing) join it (first
    come first served), the points and boxes stay those of the pixels with depth. trim: (trim,
    trim_top) of :func:`oriented_box`."""
    h, w = shape
    claimed = np.zeros((h, w), dtype=bool) if holes is not None else None
    candidates = []
    for lab in present_labels(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        if not covers_min_area(areas[sel], config):
            continue
        opts = take_rows(pts, sel)
        center, extents, rot = oriented_box(opts, plane, *trim)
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
                points=take_rows(pts, sel),
                colors=take_rows(cols, sel),
                center=center,
                extents=extents,
                rotation=rot,
            )
        )
    return proposals, new_labels
