"""Synthetic RGB-D scenes without pybullet: a numpy ray-caster for tests and benchmarks.

A table plane at z=0 (a floor below it) and boxes, cylinders and spheres on it, seen by a pinhole
camera: :func:`render_scene` returns the :class:`~core.frames.RGBDFrame` (segmentation = object index
or -1) and each object's ground-truth mask; :func:`mask_iou` compares masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.frames import CameraIntrinsics, RGBDFrame

Hit = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]
"""(distance along each ray, inf where missed; surface normal per ray)."""


@dataclass
class SyntheticObject:
    """A primitive resting on (or above) the table. kind: 'box' | 'cylinder' | 'sphere'.

    size: box (sx, sy, sz) full sides; cylinder (diameter, diameter, height); sphere (d, d, d).
    center: world centre of the primitive. yaw: rotation about +Z (boxes). color: RGB 0..255.
    """

    kind: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    color: tuple[int, int, int]
    yaw: float = 0.0

    @staticmethod
    def on_table(kind: str, xy: tuple[float, float], size: tuple[float, float, float],
                 color: tuple[int, int, int], yaw: float = 0.0) -> SyntheticObject:
        return SyntheticObject(kind, (xy[0], xy[1], size[2] / 2.0), size, color, yaw)


def look_at_cam_to_world(eye: npt.ArrayLike, target: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """OpenCV cam_to_world (x right, y down, z forward) for a camera at eye looking at target."""
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    f /= np.linalg.norm(f)
    r = np.cross(f, [0.0, 0.0, 1.0])
    if np.linalg.norm(r) < 1e-9:  # looking straight down
        r = np.array([1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    d = np.cross(f, r)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = r, d, f, eye
    return t


def _ray_box(o: npt.NDArray[np.float64], d: npt.NDArray[np.float64], obj: SyntheticObject) -> Hit:
    c = np.asarray(obj.center)
    cy, sy = np.cos(obj.yaw), np.sin(obj.yaw)
    rot = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    lo_ = (o - c) @ rot  # local origin (1,3)
    ld = d @ rot
    half = np.asarray(obj.size) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / ld
        t1 = (-half - lo_) * inv
        t2 = (half - lo_) * inv
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    t = np.where(hit, np.where(tmin > 0, tmin, np.inf), np.inf)
    p = lo_ + np.where(np.isfinite(t), t, 0.0)[:, None] * ld
    with np.errstate(invalid="ignore"):
        axis = np.argmax(np.abs(p) / half, axis=1)
    n_local = np.zeros_like(p)
    rows = np.arange(len(p))
    n_local[rows, axis] = np.sign(p[rows, axis])
    return t, n_local @ rot.T


def _ray_cylinder(o: npt.NDArray[np.float64], d: npt.NDArray[np.float64], obj: SyntheticObject) -> Hit:
    c = np.asarray(obj.center)
    r = obj.size[0] / 2.0
    hz = obj.size[2] / 2.0
    oc = o - c
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (oc[:, 0] * d[:, 0] + oc[:, 1] * d[:, 1])
    cc = oc[0, 0] ** 2 + oc[0, 1] ** 2 - r * r
    disc = b * b - 4 * a * cc
    t_side = np.full(len(d), np.inf)
    ok = disc >= 0
    with np.errstate(invalid="ignore", divide="ignore"):
        ts = (-b - np.sqrt(np.where(ok, disc, 0))) / (2 * a)
    z = oc[:, 2] + ts * d[:, 2]
    side_ok = ok & (ts > 0) & (np.abs(z) <= hz)
    t_side[side_ok] = ts[side_ok]
    with np.errstate(divide="ignore", invalid="ignore"):
        tc = (hz - oc[:, 2]) / d[:, 2]
    pc = oc + tc[:, None] * d
    cap_ok = (tc > 0) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r * r)
    t_cap = np.where(cap_ok, tc, np.inf)
    t = np.minimum(t_side, t_cap)
    p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
    n = np.zeros_like(p)
    use_cap = t_cap <= t_side
    n[use_cap] = [0, 0, 1.0]
    side = ~use_cap
    n[side, :2] = p[side, :2] / r
    return t, n


def _ray_sphere(o: npt.NDArray[np.float64], d: npt.NDArray[np.float64], obj: SyntheticObject) -> Hit:
    c = np.asarray(obj.center)
    r = obj.size[0] / 2.0
    oc = o - c
    a = np.einsum("ij,ij->i", d, d)
    b = 2 * (d @ oc[0])
    cc = float(oc[0] @ oc[0]) - r * r
    disc = b * b - 4 * a * cc
    ok = disc >= 0
    ts = (-b - np.sqrt(np.where(ok, disc, 0))) / (2 * a)
    t = np.where(ok & (ts > 0), ts, np.inf)
    p = oc + np.where(np.isfinite(t), t, 0)[:, None] * d
    return t, p / r


def render_scene(
    objects: list[SyntheticObject],
    width: int = 640,
    height: int = 480,
    vertical_fov_deg: float = 50.0,
    eye: tuple[float, float, float] = (0.0, -0.55, 0.6),
    target: tuple[float, float, float] = (0.0, 0.0, 0.0),
    table_color: tuple[int, int, int] = (150, 115, 80),
    table_half_extent: float = 0.6,
    floor_z: float = -0.7,
    light_dir: tuple[float, float, float] = (0.3, -0.4, 1.0),
    noise_std: float = 0.0,
    seed: int = 0,
) -> tuple[RGBDFrame, list[npt.NDArray[np.bool_]]]:
    """Ray-cast a table scene. Returns the frame (segmentation = object index or -1) and GT masks."""
    intr = CameraIntrinsics.from_fov(width, height, vertical_fov_deg)
    c2w = look_at_cam_to_world(eye, target)
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    dirs_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1)
    dirs_cam = dirs_cam.reshape(-1, 3)
    d = dirs_cam @ c2w[:3, :3].T  # world directions (not unit: t is then camera-z depth)
    o = c2w[:3, 3][None, :]
    n_pix = len(d)
    best_t = np.full(n_pix, np.inf)
    best_id = np.full(n_pix, -3, np.int64)  # -3 nothing, -2 floor, -1 table
    normals = np.zeros((n_pix, 3))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_tab = (0.0 - o[0, 2]) / d[:, 2]
        t_floor = (floor_z - o[0, 2]) / d[:, 2]
    p_tab = o + t_tab[:, None] * d
    on_tab = (t_tab > 0) & (np.abs(p_tab[:, 0]) <= table_half_extent) & (np.abs(p_tab[:, 1]) <= table_half_extent)
    best_t[on_tab] = t_tab[on_tab]
    best_id[on_tab] = -1
    normals[on_tab] = [0, 0, 1.0]
    fl = (~on_tab) & (t_floor > 0)
    best_t[fl] = t_floor[fl]
    best_id[fl] = -2
    normals[fl] = [0, 0, 1.0]
    for i, obj in enumerate(objects):
        fn = {"box": _ray_box, "cylinder": _ray_cylinder, "sphere": _ray_sphere}[obj.kind]
        t, n = fn(o, d, obj)
        closer = t < best_t
        best_t[closer] = t[closer]
        best_id[closer] = i
        normals[closer] = n[closer]
    light = np.asarray(light_dir, dtype=np.float64)
    light /= np.linalg.norm(light)
    shade = 0.45 + 0.55 * np.clip(normals @ light, 0.0, 1.0)
    base = np.zeros((n_pix, 3))
    base[best_id == -1] = table_color
    base[best_id == -2] = (60, 60, 60)
    for i, obj in enumerate(objects):
        base[best_id == i] = obj.color
    rgb = np.clip(base * shade[:, None], 0, 255).astype(np.uint8).reshape(height, width, 3)
    depth = np.where(np.isfinite(best_t), best_t, np.nan).astype(np.float32)
    if noise_std > 0:
        depth = depth + np.random.default_rng(seed).normal(0, noise_std, depth.shape).astype(np.float32)
    depth = depth.reshape(height, width)
    seg = np.where(best_id >= 0, best_id, -1).astype(np.int32).reshape(height, width)
    masks = [seg == i for i in range(len(objects))]
    frame = RGBDFrame(rgb=rgb, depth=depth, intrinsics=intr, cam_to_world=c2w, segmentation=seg)
    return frame, masks


def mask_iou(a: npt.NDArray[np.bool_], b: npt.NDArray[np.bool_]) -> float:
    """Intersection over union of two boolean masks (0 when both are empty)."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0
