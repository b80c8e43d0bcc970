"""The arm's silhouette over the camera image: how an operator checks a camera calibration by eye.

The arm's URDF is drawn at the measured joint states through the camera's intrinsics and the pose a
frame carries (``cam_to_world``), as RViz users overlay the robot model on the camera image: with a
right extrinsic the silhouette covers the arm in the image, with a wrong one it slides off it.
:class:`ArmSilhouette` renders the mask, :func:`draw_silhouette` draws it over an RGB image and
:func:`silhouette_miss` scores it against a mask of the arm's observed pixels (the sim's ground truth,
or :func:`depth_agreement` where a cell has none).

Why it lives in pipeline/: it needs pybullet to draw a URDF, which perception/ and core/ must not
import (``tests/unit/test_architecture.py``), and it sits beside the twin (``pipeline.twin``), the
other pybullet copy of the arm. It reads nothing of the sim: the URDF, its base pose, joint names and
positions, intrinsics and ``cam_to_world`` are all it takes, so a ROS cell's arm is drawn the same way.

Rules, and why:

- One pybullet DIRECT client per :class:`ArmSilhouette`, its own, holding the arm alone: posing the
  arm in the sim world's client would move the simulated arm (the twin's rule). With the arm alone in
  the client nothing occludes it, so the silhouette is the whole arm, also where an object stands in
  front of it in the image.
- The CPU tiny renderer, never the EGL plugin: the plugin's context is process-wide and belongs to the
  sim world when it has it (``sim.camera.EglGuard``); the tiny renderer draws the same pixels in any
  client.
- Joints are set by name: a cell reports its joints in its own order, and the URDF's is no promise.
  An unknown name is malformed input (``ValueError``); joints a cell does not report stay where the
  last call left them (the URDF's zero at first).
- The projection comes from the intrinsics by
  :func:`core.geometry.opengl_projection_from_intrinsics`, the exact inverse of the sim's
  ``intrinsics_from_projection``, so a point lands on the pixel the pinhole model gives it, an
  off-centre principal point included.
- Calls are serialised by a lock: a pybullet client is not safe to use from two threads at once.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from types import TracebackType

import cv2
import numpy as np
import numpy.typing as npt
import pybullet as p

from core.arm import ArmDescription
from core.frames import CameraIntrinsics
from core.geometry import cam_to_world_to_opengl_view, matrix_to_quat_xyzw, opengl_projection_from_intrinsics
from core.palette import ARM_SILHOUETTE_COLOUR, RGB

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

NEAR_M = 0.02
FAR_M = 10.0
"""The silhouette's clipping range: any arm a fixed or wrist camera sees lies within it."""
DEPTH_TOLERANCE_M = 0.03
""":func:`depth_agreement`: a silhouette pixel is on the arm when the camera's depth there is within
this of the model's: wider than a depth camera's noise at a metre, narrower than an arm link is deep."""
OUTLINE_PX = 2
FILL_ALPHA = 0.25


@dataclass(frozen=True)
class Silhouette:
    """The arm drawn through one camera: mask (H, W bool, the arm's pixels), depth (H, W float32, the
    model's depth along the camera's z where the mask is set, NaN elsewhere), render_ms (how long the
    render took)."""

    mask: BoolArray
    depth: npt.NDArray[np.float32]
    render_ms: float

    @property
    def pixel_count(self) -> int:
        return int(np.count_nonzero(self.mask))


def silhouette_miss(silhouette: BoolArray, observed: BoolArray) -> float:
    """The share of the silhouette's pixels outside ``observed`` (the arm's pixels in the image), in
    [0, 1]: 0 when the silhouette lies on the arm, near 1 when it missed it. 0 for an empty silhouette
    (the arm out of view: nothing drawn, nothing wrong)."""
    silhouette = np.asarray(silhouette, dtype=bool)
    observed = np.asarray(observed, dtype=bool)
    if silhouette.shape != observed.shape:
        raise ValueError(f"silhouette {silhouette.shape} and observed mask {observed.shape} differ in size")
    total = int(np.count_nonzero(silhouette))
    if total == 0:
        return 0.0
    return float(np.count_nonzero(silhouette & ~observed)) / total


def depth_agreement(silhouette: Silhouette, observed_depth: npt.ArrayLike,
                    tolerance_m: float = DEPTH_TOLERANCE_M) -> BoolArray:
    """The silhouette's pixels where the camera's depth agrees with the model's within ``tolerance_m``:
    an observed mask of the arm for cells that know no ground truth (a real camera). Where the
    silhouette slid off the arm the camera sees the table or the floor behind it, far deeper; pixels
    without depth (NaN or 0) do not agree."""
    depth = np.asarray(observed_depth, dtype=np.float32)
    if depth.shape != silhouette.mask.shape:
        raise ValueError(f"depth {depth.shape} and silhouette {silhouette.mask.shape} differ in size")
    with np.errstate(invalid="ignore"):
        close = np.abs(depth - silhouette.depth) <= tolerance_m
    return silhouette.mask & close & (depth > 0.0)


def silhouette_outline(mask: BoolArray, thickness_px: int = OUTLINE_PX) -> BoolArray:
    """The mask's boundary pixels, ``thickness_px`` wide, inside the mask."""
    mask = np.asarray(mask, dtype=bool)
    if thickness_px < 1:
        raise ValueError(f"thickness_px must be >= 1, got {thickness_px}")
    kernel = np.ones((2 * thickness_px + 1, 2 * thickness_px + 1), np.uint8)
    # Padded with "outside": the arm cut by the image's edge gets no outline along the edge, where it
    # does not end.
    inner = cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)
    return mask & ~inner


def draw_silhouette(rgb: npt.NDArray[np.uint8], mask: BoolArray, *, colour: RGB = ARM_SILHOUETTE_COLOUR,
                    fill_alpha: float = FILL_ALPHA, outline_px: int = OUTLINE_PX) -> npt.NDArray[np.uint8]:
    """A copy of ``rgb`` (H, W, 3) with ``mask`` tinted at ``fill_alpha`` and outlined in ``colour``: the
    image shows through the fill, so the operator sees the arm under the silhouette, and the outline
    shows where the two part."""
    image = np.array(rgb, dtype=np.uint8)
    mask = np.asarray(mask, dtype=bool)
    if image.shape[:2] != mask.shape:
        raise ValueError(f"image {image.shape[:2]} and silhouette {mask.shape} differ in size")
    if not 0.0 <= fill_alpha <= 1.0:
        raise ValueError(f"fill_alpha must be in [0, 1], got {fill_alpha}")
    tint = np.array(colour, dtype=np.float32)
    if fill_alpha > 0.0:
        image[mask] = ((1.0 - fill_alpha) * image[mask] + fill_alpha * tint).astype(np.uint8)
    image[silhouette_outline(mask, outline_px)] = np.array(colour, dtype=np.uint8)
    return image


class ArmSilhouette:
    """Renders one arm's silhouette through any camera, in a pybullet client of its own.

    Close it (or use it as a context manager) to free the client.
    """

    def __init__(self, arm: ArmDescription) -> None:
        self.arm = arm
        self._lock = threading.Lock()
        self._client: int | None = p.connect(p.DIRECT)
        try:
            pose = np.asarray(arm.base_pose, dtype=np.float64)
            self._robot = p.loadURDF(
                str(arm.urdf), pose[:3, 3].tolist(), matrix_to_quat_xyzw(pose[:3, :3]).tolist(),
                useFixedBase=True, physicsClientId=self._client,
            )
            count = p.getNumJoints(self._robot, physicsClientId=self._client)
            self._joint_index: dict[str, int] = {}
            for j in range(count):
                info = p.getJointInfo(self._robot, j, physicsClientId=self._client)
                if info[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                    self._joint_index[info[1].decode()] = j
        except BaseException:
            self.close()
            raise

    @property
    def client(self) -> int:
        if self._client is None:
            raise RuntimeError("the arm silhouette is closed")
        return self._client

    def render(self, joint_names: tuple[str, ...] | list[str], joint_positions: npt.ArrayLike,
               intrinsics: CameraIntrinsics, cam_to_world: npt.ArrayLike) -> Silhouette:
        """The arm at ``joint_positions`` (of ``joint_names``) seen through ``intrinsics`` from
        ``cam_to_world`` (OpenCV camera -> world)."""
        names = tuple(joint_names)
        q = np.asarray(joint_positions, dtype=np.float64).reshape(-1)
        if len(names) != q.size:
            raise ValueError(f"{len(names)} joint names for {q.size} positions")
        if not np.all(np.isfinite(q)):
            raise ValueError("joint positions must be finite")
        unknown = [n for n in names if n not in self._joint_index]
        if unknown:
            raise ValueError(f"the arm's URDF has no movable joints {unknown}")
        pose = np.asarray(cam_to_world, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise ValueError("cam_to_world must be a finite 4x4 matrix")
        k = intrinsics
        width, height = int(k.width), int(k.height)
        view = cam_to_world_to_opengl_view(pose)
        projection = opengl_projection_from_intrinsics(width, height, k.fx, k.fy, k.cx, k.cy, NEAR_M, FAR_M)
        with self._lock:
            c = self.client
            started = time.perf_counter()
            for name, value in zip(names, q, strict=True):
                p.resetJointState(self._robot, self._joint_index[name], float(value), 0.0, physicsClientId=c)
            _, _, _, depth_buf, seg = p.getCameraImage(
                width, height, viewMatrix=view, projectionMatrix=projection, renderer=p.ER_TINY_RENDERER,
                shadow=0, physicsClientId=c,
            )
            render_ms = 1e3 * (time.perf_counter() - started)
        mask = np.asarray(seg, dtype=np.int64).reshape(height, width) == self._robot
        d = np.asarray(depth_buf, dtype=np.float64).reshape(height, width)
        depth = (FAR_M * NEAR_M / (FAR_M - (FAR_M - NEAR_M) * d)).astype(np.float32)
        depth[~mask] = np.nan
        mask.flags.writeable = False
        depth.flags.writeable = False
        return Silhouette(mask=mask, depth=depth, render_ms=render_ms)

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        with self._lock:
            if self._client is not None:
                try:
                    p.disconnect(physicsClientId=self._client)
                finally:
                    self._client = None

    def __enter__(self) -> ArmSilhouette:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
