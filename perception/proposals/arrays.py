"""Small array helpers the proposal steps share: row gathers, label sets, open3d clouds."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import open3d as o3d


def take_rows(a: npt.NDArray, idx: npt.NDArray[np.int64]) -> npt.NDArray:
    """``a[idx]`` for integer row indices, as a new array (np.take along axis 0 gathers (N, 3) rows
    faster than fancy indexing)."""
    return np.take(a, idx, axis=0)


def present_labels(labels: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The sorted non-negative labels that occur (a bincount: faster than np.unique for this)."""
    valid = labels[labels >= 0]
    return np.flatnonzero(np.bincount(valid)) if len(valid) else np.zeros(0, np.int64)


def members_by_label(idx: npt.NDArray[np.int64], labels: npt.NDArray[np.int64]) -> dict[int, npt.NDArray[np.int64]]:
    """label -> the entries of ``idx`` with that label (one stable sort, not a scan per label)."""
    order = np.argsort(labels, kind="stable")
    labs, starts = np.unique(labels[order], return_index=True)
    bounds = [*starts.tolist(), len(order)]
    return {int(lab): idx[order[bounds[i]:bounds[i + 1]]] for i, lab in enumerate(labs)}


def to_open3d(points: npt.NDArray[np.float64]) -> o3d.geometry.PointCloud:
    """An open3d cloud of (N, 3) points (copied as contiguous float64)."""
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pcd
