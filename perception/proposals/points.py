"""A depth frame's valid pixels as world points, through per-pixel rays cached per camera."""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from core.frames import RGBDFrame
from core.pointcloud import depth_to_points
from perception.proposals.arrays import take_rows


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
    does) and passes it to :func:`~perception.proposals.propose_objects`."""

    def __init__(self, max_cameras: int = 8) -> None:
        self.max_cameras = int(max_cameras)
        self._rays: OrderedDict[tuple[object, ...], npt.NDArray[np.float64]] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._rays)

    def rays(self, frame: RGBDFrame) -> npt.NDArray[np.float64]:
        """The frame's camera's rays (read-only), computed on its first frame."""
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
    pixels only from per-pixel rays (``rays`` caches them per camera) and elementwise: a (N, 3) x
    (3, 3) product would go through multithreaded BLAS, whose threads cost more than this small
    product and compete with the rest of the process for the cores.
    """
    depth = np.asarray(frame.depth)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(depth) & (depth > 0)
    flat_idx = np.flatnonzero(valid.ravel())
    z = depth.ravel()[flat_idx].astype(np.float64)
    pts = take_rows(rays.rays(frame) if rays is not None else pixel_rays(frame), flat_idx)
    pts *= z[:, None]
    pts += np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3]
    return flat_idx, pts
