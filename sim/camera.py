"""The sim's RGB-D camera: renders an :class:`core.frames.RGBDFrame` from a pybullet client.

Output contract (same with the EGL plugin or the CPU tiny renderer): rgb uint8 (H, W, 3), metric
depth float32 along the camera z axis (NaN on background), segmentation int32 holding the
project's object ids (``SceneObject.object_id``; -1 for table, tray, robot and background),
intrinsics from the projection matrix, and ``cam_to_world`` in the OpenCV camera convention.
``frame.meta['renderer']`` says which renderer produced the frame.

Depth noise (``CameraConfig.depth_noise``, see ``sim.noise``): 'none' (default), 'dex' (the clutter
protocol's) or 'sensor' (dex plus structured-light edge effects), applied to the depth only and drawn from
a generator seeded by (``CameraConfig.noise_seed``, capture key) so that a capture's noise is repeatable:
the key is the ``capture_index`` the caller passes, else the frame's sim time in microseconds (two renders
at the same sim time then share their noise). ``frame.meta['depth_noise']`` names the kind and
``frame.meta['depth_noise_key']`` the seed and key used.
"""

from __future__ import annotations

import contextlib
import os
import pkgutil
import sys
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.frames import CameraIntrinsics, RGBDFrame
from core.geometry import opengl_view_to_cam_to_world
from sim.noise import DepthNoise, apply_depth_noise, check_kind, noise_rng


@dataclass(frozen=True)
class CameraConfig:
    """A fixed pinhole camera. fov_deg is the vertical field of view. Default: in front of the
    table, above it, looking down at the workspace, so every object and the tray are in view.
    depth_noise / noise_seed: the depth noise model and its seed (see the module); give each round of a
    benchmark its own noise_seed (e.g. the scene seed), or every round draws the same noise sequence.
    exposure / tint: the sensor's gain and its per-channel (r, g, b) white balance, applied to the rendered
    colour (clipped to 0-255): how a dim room or a warm lamp reaches the image. They exist because the EGL
    renderer ignores pybullet's light parameters (``light_direction`` changes only the tiny renderer's
    frames); 1.0 and (1, 1, 1), the defaults, leave the render untouched."""

    width: int = 640
    height: int = 480
    fov_deg: float = 55.0
    eye: tuple[float, float, float] = (0.95, 0.0, 0.90)
    target: tuple[float, float, float] = (0.45, 0.03, 0.0)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    near: float = 0.05
    far: float = 4.0
    light_direction: tuple[float, float, float] = (0.6, -0.4, 1.0)
    depth_noise: DepthNoise = "none"
    noise_seed: int = 0
    exposure: float = 1.0
    tint: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        check_kind(self.depth_noise)
        if self.noise_seed < 0:
            raise ValueError("noise_seed must be >= 0")
        if not self.exposure > 0 or not all(t > 0 for t in self.tint):
            raise ValueError("exposure and tint must be > 0")

    def view_matrix(self, client: int) -> list[float]:
        return list(p.computeViewMatrix(self.eye, self.target, self.up, physicsClientId=client))

    def projection_matrix(self, client: int) -> list[float]:
        return list(
            p.computeProjectionMatrixFOV(
                self.fov_deg, self.width / self.height, self.near, self.far, physicsClientId=client
            )
        )


def camera_pose(config: CameraConfig) -> npt.NDArray[np.float64]:
    """Where ``config`` puts the camera: its ``cam_to_world`` (OpenCV camera frame -> world), the truth a
    sim frame carries unless the world reports a calibrated pose instead."""
    return opengl_view_to_cam_to_world(p.computeViewMatrix(config.eye, config.target, config.up))


def camera_at(config: CameraConfig, cam_to_world: npt.ArrayLike) -> CameraConfig:
    """``config`` with its pose replaced by ``cam_to_world`` (optics, noise and light kept): the eye at
    the frame's origin, looking along its +z, its -y as up, so any rotation (roll included) renders."""
    pose = np.asarray(cam_to_world, dtype=np.float64)
    eye = pose[:3, 3]
    target = eye + pose[:3, 2]
    up = -pose[:3, 1]
    return replace(config, eye=tuple(float(v) for v in eye), target=tuple(float(v) for v in target),
                   up=tuple(float(v) for v in up))


class EglGuard:
    """Which client holds the EGL plugin in this process.

    With two EGL-backed clients alive, disconnecting one can segfault the next render of the other
    (the plugin's GL context is process-wide). So only one client at a time
    gets EGL; others fall back to the tiny renderer. This is the one piece of process-wide state
    in ``sim`` and it exists because the plugin's is.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._owner: object | None = None

    def acquire(self, token: object) -> bool:
        with self._lock:
            if self._owner is None:
                self._owner = token
                return True
            return self._owner is token

    def release(self, token: object) -> None:
        with self._lock:
            if self._owner is token:
                self._owner = None


EGL_GUARD = EglGuard()


@contextlib.contextmanager
def quiet_native_stdout() -> Iterator[None]:
    """Silence C-level prints on fd 1 (the EGL plugin writes its GL banner there), so that
    stdout stays machine-readable for the CLI and benchmarks."""
    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


def try_load_egl(client: int) -> bool:
    """Load the EGL renderer plugin into ``client``; call before any body is loaded.

    Returns True when the plugin loaded; False means frames come from ER_TINY_RENDERER. The caller
    must hold :data:`EGL_GUARD` (see :class:`EglGuard`).
    """
    try:
        loader = pkgutil.get_loader("eglRenderer")
    except Exception:  # a missing module simply means no EGL
        loader = None
    if loader is None:
        return False
    filename = loader.get_filename()  # type: ignore[attr-defined]
    with quiet_native_stdout():
        plugin = p.loadPlugin(filename, "_eglRendererPlugin", physicsClientId=client)
    return plugin >= 0


def intrinsics_from_projection(projection: list[float], width: int, height: int) -> CameraIntrinsics:
    """Pinhole intrinsics equivalent to an OpenGL projection matrix (column-major 16 floats).

    Pixel centres are at integer coordinates (OpenCV), so the principal point is (W-1)/2, (H-1)/2.
    """
    proj = np.asarray(projection, dtype=np.float64).reshape(4, 4, order="F")
    fx = proj[0, 0] * width / 2.0
    fy = proj[1, 1] * height / 2.0
    cx = (1.0 - proj[0, 2]) * width / 2.0 - 0.5
    cy = (1.0 + proj[1, 2]) * height / 2.0 - 0.5
    return CameraIntrinsics(width, height, float(fx), float(fy), float(cx), float(cy))


def render_body_ids(client: int, config: CameraConfig, use_egl: bool = False) -> npt.NDArray[np.int64]:
    """The pybullet body seen at each pixel from ``config`` (H, W; -1 where none): a segmentation-only
    render for ground truth that :func:`render`'s frame does not carry."""
    _, _, _, _, seg = p.getCameraImage(
        config.width,
        config.height,
        viewMatrix=config.view_matrix(client),
        projectionMatrix=config.projection_matrix(client),
        renderer=p.ER_BULLET_HARDWARE_OPENGL if use_egl else p.ER_TINY_RENDERER,
        lightDirection=list(config.light_direction),
        shadow=0,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
    )
    seg_raw = np.asarray(seg, dtype=np.int64).reshape(config.height, config.width)
    return np.where(seg_raw >= 0, seg_raw & 0xFFFFFF, -1)


def render_body_mask(client: int, config: CameraConfig, body: int, use_egl: bool = False) -> npt.NDArray[np.bool_]:
    """Where ``body`` is seen from ``config`` (H, W bool), what it does not hide behind other bodies.

    Ground truth that :func:`render`'s segmentation leaves out (it labels objects only; the robot is
    -1), for judging an overlay of that body against the image (the arm's silhouette): a render of its
    own, so what every frame carries stays as the module states."""
    return render_body_ids(client, config, use_egl) == body


def widened(config: CameraConfig, factor: int) -> CameraConfig:
    """The same camera with an image ``factor`` times as wide and tall at the same focal length and pose, so
    the original image is its centre window; noise-free (it is for ground truth)."""
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    half = np.tan(np.deg2rad(config.fov_deg) / 2.0) * factor
    return replace(config, width=config.width * factor, height=config.height * factor,
                   fov_deg=float(np.rad2deg(2.0 * np.arctan(half))), depth_noise="none")


def in_frame_shares(
    client: int, config: CameraConfig, bodies: Mapping[int, int], use_egl: bool = False
) -> dict[int, float]:
    """Per project object id (``bodies``: body id -> object id), the share of its projection that lies in
    the image: its pixels in a render twice as wide and tall (:func:`widened`) that fall in the image's
    window, over all its pixels there. Occlusion by other bodies counts as in :func:`render`; an object
    seen nowhere gets 0, one the wider render still cuts gets an upper bound."""
    wide = widened(config, 2)
    body_ids = render_body_ids(client, wide, use_egl)
    y0, x0 = (wide.height - config.height) // 2, (wide.width - config.width) // 2
    window = body_ids[y0 : y0 + config.height, x0 : x0 + config.width]
    shares = {}
    for body, obj in bodies.items():
        total = int(np.count_nonzero(body_ids == body))
        shares[obj] = float(np.count_nonzero(window == body)) / total if total else 0.0
    return shares


def render(
    client: int,
    config: CameraConfig,
    body_to_object: Mapping[int, int] | None = None,
    use_egl: bool = False,
    timestamp_s: float = 0.0,
    capture_index: int | None = None,
) -> RGBDFrame:
    """Render one RGB-D frame. ``body_to_object`` maps pybullet body ids to project object ids;
    bodies not in it (table, tray, robot) and background get -1. ``use_egl`` says whether the
    client has the EGL plugin loaded (then ER_BULLET_HARDWARE_OPENGL is used). ``capture_index``
    keys the depth noise (default: the sim time, see the module)."""
    view = config.view_matrix(client)
    proj = config.projection_matrix(client)
    renderer = p.ER_BULLET_HARDWARE_OPENGL if use_egl else p.ER_TINY_RENDERER
    _, _, rgba, depth_buf, seg = p.getCameraImage(
        config.width,
        config.height,
        viewMatrix=view,
        projectionMatrix=proj,
        renderer=renderer,
        lightDirection=list(config.light_direction),
        shadow=0,
        flags=p.ER_SEGMENTATION_MASK_OBJECT_AND_LINKINDEX,
        physicsClientId=client,
    )
    h, w = config.height, config.width
    rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
    if config.exposure != 1.0 or config.tint != (1.0, 1.0, 1.0):
        gain = config.exposure * np.asarray(config.tint, dtype=np.float32)
        rgb = np.clip(np.rint(rgb.astype(np.float32) * gain), 0, 255).astype(np.uint8)
    d = np.asarray(depth_buf, dtype=np.float64).reshape(h, w)
    near, far = config.near, config.far
    depth = (far * near / (far - (far - near) * d)).astype(np.float32)
    seg_raw = np.asarray(seg, dtype=np.int64).reshape(h, w)
    background = (seg_raw < 0) | (d >= 1.0 - 1e-7)
    depth[background] = np.nan
    bodies = np.where(seg_raw >= 0, seg_raw & 0xFFFFFF, -1)
    seg_out = np.full((h, w), -1, dtype=np.int32)
    for body, obj in (body_to_object or {}).items():
        seg_out[bodies == body] = obj
    intrinsics = intrinsics_from_projection(proj, w, h)
    meta = {"renderer": "egl" if use_egl else "tiny", "source": "sim", "depth_noise": config.depth_noise}
    if config.depth_noise != "none":
        key = capture_index if capture_index is not None else round(max(timestamp_s, 0.0) * 1e6)
        rng = noise_rng(config.noise_seed, key)
        depth, _ = apply_depth_noise(depth, config.depth_noise, rng, fx=intrinsics.fx)
        meta["depth_noise_key"] = f"{config.noise_seed}:{'capture' if capture_index is not None else 'time_us'}:{key}"
    return RGBDFrame(
        rgb=rgb,
        depth=depth,
        intrinsics=intrinsics,
        cam_to_world=opengl_view_to_cam_to_world(view),
        segmentation=seg_out,
        timestamp_s=timestamp_s,
        meta=meta,
    )
