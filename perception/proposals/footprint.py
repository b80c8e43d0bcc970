"""Footprints on the table: whether one part's points stand over another's (the same object seen with a
step inside it) or beside it (two objects: solid objects cannot share a footprint unless stacked)."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

FOOTPRINT_CELL = 0.0025
"""Grid cell (m) on which a part's footprint is tested against a group's convex hull."""


def footprint_overlap(
    part: npt.NDArray[np.float64], group: npt.NDArray[np.float64], cell: float = FOOTPRINT_CELL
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
