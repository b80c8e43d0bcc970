"""Masking the workspace bounds and the known fixtures (robot links, tray) out of the cloud."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.frames import RGBDFrame
from perception.proposals.arrays import take_rows
from perception.proposals.config import Box, ProposalConfig


def points_outside_fixtures(
    pts: npt.NDArray[np.float64],
    config: ProposalConfig,
    flat_idx: npt.NDArray[np.int64] | None = None,
    frame: RGBDFrame | None = None,
    boxes: tuple[Box, ...] | None = None,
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
    if frame is not None and flat_idx is not None:
        behind_camera = _drop_in_projected_boxes(pts, flat_idx, frame, boxes, keep)
    else:
        behind_camera = list(boxes)
    if behind_camera:
        _drop_in_boxes(pts, behind_camera, keep)
    return keep


def _drop_in_projected_boxes(
    pts: npt.NDArray[np.float64],
    flat_idx: npt.NDArray[np.int64],
    frame: RGBDFrame,
    boxes: tuple[Box, ...],
    keep: npt.NDArray[np.bool_],
) -> list[Box]:
    """Clear (in place) ``keep`` for the points inside a box, testing each box only on the points whose
    pixels lie in its corners' image rectangle. Returns the boxes that reach behind the camera (their
    corners do not project), left for :func:`_drop_in_boxes`."""
    behind_camera: list[Box] = []
    h, w = np.asarray(frame.depth).shape[:2]
    intr = frame.intrinsics
    world_to_cam = np.linalg.inv(np.asarray(frame.cam_to_world, dtype=np.float64))
    pix2pt = np.full(h * w, -1, dtype=np.int64)
    pix2pt[flat_idx] = np.arange(len(flat_idx))
    for lo_b, hi_b in boxes:
        corners = np.array([[x, y, z] for x in (lo_b[0], hi_b[0]) for y in (lo_b[1], hi_b[1]) for z in (lo_b[2], hi_b[2])])
        cc = corners @ world_to_cam[:3, :3].T + world_to_cam[:3, 3]
        if (cc[:, 2] <= 1e-3).any():
            behind_camera.append((lo_b, hi_b))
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
        c = take_rows(pts, cand)
        inside = (
            (c[:, 0] >= lo_b[0]) & (c[:, 0] <= hi_b[0]) & (c[:, 1] >= lo_b[1]) & (c[:, 1] <= hi_b[1])
            & (c[:, 2] >= lo_b[2]) & (c[:, 2] <= hi_b[2])
        )
        keep[cand[inside]] = False
    return behind_camera


def _drop_in_boxes(pts: npt.NDArray[np.float64], boxes: list[Box], keep: npt.NDArray[np.bool_]) -> None:
    """Clear (in place) ``keep`` for the points inside any of ``boxes``, testing only the points inside
    the union of the boxes' bounds, one coordinate column at a time."""
    x, y, z = (np.ascontiguousarray(pts[:, k]) for k in range(3))
    lo_all = np.min([b[0] for b in boxes], axis=0)
    hi_all = np.max([b[1] for b in boxes], axis=0)
    near = np.flatnonzero(
        (x >= lo_all[0]) & (x <= hi_all[0]) & (y >= lo_all[1]) & (y <= hi_all[1]) & (z >= lo_all[2]) & (z <= hi_all[2])
    )
    xn, yn, zn = x[near], y[near], z[near]
    drop = np.zeros(len(near), dtype=bool)
    for lo_b, hi_b in boxes:
        drop |= (xn >= lo_b[0]) & (xn <= hi_b[0]) & (yn >= lo_b[1]) & (yn <= hi_b[1]) & (zn >= lo_b[2]) & (zn <= hi_b[2])
    keep[near[drop]] = False
