"""Candidate grasp poses for one target (see the package docstring for what is generated and why).

Poses are 4x4 world matrices in the gripper frame of ``core.geometry`` (+Z approach, +Y closing).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.geometry import cross3, rotation_about_z
from manipulation.grasps.checks import between_pads, to_local
from manipulation.grasps.config import FloatArray, SideClosing
from manipulation.grasps.context import PlanningContext


def frame_rotation(closing: FloatArray, approach: FloatArray) -> FloatArray:
    """Gripper rotation closing along ``closing``, approaching along ``approach`` made orthogonal to it."""
    y = closing / np.linalg.norm(closing)
    z = approach - (approach @ y) * y
    z /= np.linalg.norm(z)
    return np.column_stack([cross3(y, z), y, z])


def top_rotation(yaw: float) -> FloatArray:
    """Approach straight down, closing axis at ``yaw`` in the horizontal plane."""
    rz = rotation_about_z(yaw)
    return frame_rotation(rz[:, 0], np.array([0.0, 0.0, -1.0]))


def side_rotation(direction: float, closing: SideClosing) -> FloatArray:
    """Horizontal approach along ``direction`` (radians about +Z), closing horizontal or vertical."""
    approach = np.array([np.cos(direction), np.sin(direction), 0.0])
    if closing == "horizontal":
        y = np.array([-np.sin(direction), np.cos(direction), 0.0])
    elif closing == "vertical":
        y = np.array([0.0, 0.0, 1.0])
    else:
        raise ValueError(f"side closing must be 'horizontal' or 'vertical', not {closing!r}")
    return np.column_stack([cross3(y, approach), y, approach])


def place(rotation: FloatArray, center: FloatArray, ctx: PlanningContext, min_tip_z: float | None) -> FloatArray:
    """Pose with the tips ``contact_fraction * finger_depth`` past the object's entry face, centred."""
    g, cfg = ctx.gripper, ctx.config
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = center
    local = to_local(ctx.obj, pose)
    lane = np.abs(local[:, 0]) <= g.finger_width / 2.0
    entry = float(local[lane, 2].min()) if lane.any() else float(local[:, 2].min())
    pose[:3, 3] = center + rotation[:, 2] * (entry + cfg.contact_fraction * g.finger_depth - g.tip_offset)
    tip_z = pose[2, 3] + rotation[2, 2] * g.tip_offset
    if min_tip_z is not None and tip_z < min_tip_z:
        pose[:3, 3] += rotation[:, 2] * ((min_tip_z - tip_z) / rotation[2, 2])
    local = to_local(ctx.obj, pose)
    pads = local[between_pads(local, g, cfg.wall_gap)]
    if len(pads):
        pose[:3, 3] += rotation[:, 1] * (pads[:, 1].min() + pads[:, 1].max()) / 2.0
    return pose


def _side_height(ctx: PlanningContext, top: float, bottom: float, closing: SideClosing) -> float:
    """Height of a side grasp: mid-height, a horizontal closing no lower than the hand body allows."""
    mid = (top + bottom) / 2.0
    if closing != "horizontal":
        return mid
    # the hand body (palm_thickness tall here) must clear the table
    floor = ctx.table_height + ctx.gripper.palm_thickness / 2.0 + ctx.config.side_palm_table_clearance
    return min(max(mid, floor), top - 0.005)


def _farthest_points(points: FloatArray, k: int) -> npt.NDArray[np.int64]:
    """Indices of ``k`` points spread by greedy farthest-point sampling (deterministic start)."""
    if len(points) <= k:
        return np.arange(len(points))

    def sq(d: FloatArray) -> FloatArray:
        return np.einsum("ij,ij->i", d, d)

    chosen = [int(np.argmax(sq(points - points.mean(axis=0))))]
    dist = sq(points - points[chosen[0]])
    for _ in range(k - 1):
        i = int(np.argmax(dist))
        chosen.append(i)
        dist = np.minimum(dist, sq(points - points[i]))
    return np.asarray(chosen)


def _antipodal_centres(ctx: PlanningContext) -> list[tuple[FloatArray, FloatArray]]:
    """(centre, horizontal closing axis) of the material stretch through sampled side points."""
    cfg, g, obj, nrm = ctx.config, ctx.gripper, ctx.obj, ctx.normals
    if cfg.n_antipodal <= 0:
        return []
    horiz = np.linalg.norm(nrm[:, :2], axis=1)
    eligible = np.flatnonzero((horiz > 0.7) & (obj[:, 2] > ctx.table_height + cfg.table_points_margin))
    if len(eligible) == 0:
        return []
    out = []
    for i in eligible[_farthest_points(obj[eligible], cfg.n_antipodal)]:
        y = np.array([nrm[i, 0], nrm[i, 1], 0.0]) / horiz[i]
        d = obj[:, :2] - obj[i, :2]
        t = d @ y[:2]
        radial = np.abs(d @ np.array([-y[1], y[0]]))
        ts = np.sort(t[radial <= g.finger_width / 2.0])
        if len(ts) < 2:
            continue
        k = int(np.searchsorted(ts, 0.0))
        gaps = np.flatnonzero(np.diff(ts) > cfg.wall_gap)
        lo_gap = gaps[gaps < k]
        hi_gap = gaps[gaps >= k]
        lo = ts[lo_gap[-1] + 1] if len(lo_gap) else ts[0]
        hi = ts[hi_gap[0]] if len(hi_gap) else ts[-1]
        if hi - lo < 0.003:
            continue
        centre = obj[i].copy()
        centre[:2] += y[:2] * (lo + hi) / 2.0
        out.append((centre, y))
    return out


def _dedupe(poses: list[FloatArray]) -> list[FloatArray]:
    """Drop near-duplicates: within 4 mm, closing axes (either sign) and approaches within 10 deg."""
    if not poses:
        return []
    stack = np.stack(poses)
    pos, y, z = stack[:, :3, 3], stack[:, :3, 1], stack[:, :3, 2]
    kept: list[int] = []
    for i in range(len(poses)):
        if kept:
            k = np.asarray(kept)
            d = pos[k] - pos[i]
            same = (
                (np.einsum("ij,ij->i", d, d) < 0.004**2)
                & (np.abs(y[k] @ y[i]) > 0.985)
                & (z[k] @ z[i] > 0.985)
            )
            if same.any():
                continue
        kept.append(i)
    return [poses[i] for i in kept]


def generate(ctx: PlanningContext) -> list[FloatArray]:
    """Every candidate pose for the context's target (antipodal, top-down, side), near-duplicates dropped."""
    cfg = ctx.config
    obj = ctx.obj
    top, bottom = float(obj[:, 2].max()), float(obj[:, 2].min())
    min_tip = ctx.table_height + cfg.tip_table_clearance
    poses: list[FloatArray] = []

    for centre, y in _antipodal_centres(ctx):
        poses.append(place(frame_rotation(y, np.array([0.0, 0.0, -1.0])), np.array([centre[0], centre[1], top]), ctx, min_tip))
        if cfg.antipodal_side:
            side = cross3([0.0, 0.0, 1.0], y)
            for a in (side, -side):
                rot = frame_rotation(y, a)
                height = _side_height(ctx, top, bottom, "horizontal")
                poses.append(place(rot, np.array([centre[0], centre[1], height]), ctx, None))

    base = ctx.narrow_angle
    for yaw in base + np.linspace(0.0, np.pi, max(cfg.n_top_yaws, 0), endpoint=False):
        centre = np.array([ctx.centroid[0], ctx.centroid[1], top])
        poses.append(place(top_rotation(yaw), centre, ctx, min_tip))
    for direction in base + np.linspace(0.0, 2.0 * np.pi, max(cfg.n_side_directions, 0), endpoint=False):
        for closing in cfg.side_closings:
            centre = np.array([ctx.centroid[0], ctx.centroid[1], _side_height(ctx, top, bottom, closing)])
            poses.append(place(side_rotation(direction, closing), centre, ctx, None))

    return _dedupe(poses)


