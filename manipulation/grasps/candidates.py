"""Candidate grasp poses for one target (see the package docstring for what is generated and why).

Poses are 4x4 world matrices in the gripper frame of ``core.geometry`` (+Z approach, +Y closing).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.geometry import cross3, rotation_about_z
from manipulation.grasps.checks import pads_y_range, to_local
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


def place_all(
    rotations: FloatArray, centres: FloatArray, ctx: PlanningContext, min_tip_z: npt.NDArray[np.float64]
) -> FloatArray:
    """(P, 4, 4) poses, each with its tips ``contact_fraction * finger_depth`` past the object's entry
    face along its approach and centred between the pads. rotations (P, 3, 3), centres (P, 3);
    min_tip_z (P,): the lowest world z the tips may reach, NaN for no limit."""
    g, cfg = ctx.gripper, ctx.config
    poses = np.tile(np.eye(4), (len(rotations), 1, 1))
    poses[:, :3, :3] = rotations
    poses[:, :3, 3] = centres
    approach, closing = rotations[:, :, 2], rotations[:, :, 1]
    first = to_local(ctx.obj, poses)  # (P, N, 3): the object in each pose's gripper frame
    lane = np.abs(first[:, :, 0]) <= g.finger_width / 2.0
    entry = np.where(lane.any(axis=1), np.where(lane, first[:, :, 2], np.inf).min(axis=1), first[:, :, 2].min(axis=1))
    poses[:, :3, 3] = centres + approach * (entry + cfg.contact_fraction * g.finger_depth - g.tip_offset)[:, None]
    tip_z = poses[:, 2, 3] + rotations[:, 2, 2] * g.tip_offset
    with np.errstate(invalid="ignore"):  # NaN limits compare False: no lift
        low = tip_z < min_tip_z
    if low.any():
        poses[low, :3, 3] += approach[low] * ((min_tip_z[low] - tip_z[low]) / rotations[low, 2, 2])[:, None]
    lo, hi = pads_y_range(to_local(ctx.obj, poses), g, cfg.wall_gap)
    found = np.isfinite(lo)
    poses[found, :3, 3] += closing[found] * ((lo[found] + hi[found]) / 2.0)[:, None]
    return poses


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
    # (rotation, centre, lowest tip z or NaN) of each pose before it is placed on the object
    seeds: list[tuple[FloatArray, FloatArray, float]] = []

    for centre, y in _antipodal_centres(ctx):
        seeds.append((frame_rotation(y, np.array([0.0, 0.0, -1.0])), np.array([centre[0], centre[1], top]), min_tip))
        if cfg.antipodal_side:
            side = cross3([0.0, 0.0, 1.0], y)
            for a in (side, -side):
                rot = frame_rotation(y, a)
                height = _side_height(ctx, top, bottom, "horizontal")
                seeds.append((rot, np.array([centre[0], centre[1], height]), np.nan))

    base = ctx.narrow_angle
    for yaw in base + np.linspace(0.0, np.pi, max(cfg.n_top_yaws, 0), endpoint=False):
        centre = np.array([ctx.centroid[0], ctx.centroid[1], top])
        seeds.append((top_rotation(yaw), centre, min_tip))
    for direction in base + np.linspace(0.0, 2.0 * np.pi, max(cfg.n_side_directions, 0), endpoint=False):
        for closing in cfg.side_closings:
            centre = np.array([ctx.centroid[0], ctx.centroid[1], _side_height(ctx, top, bottom, closing)])
            seeds.append((side_rotation(direction, closing), centre, np.nan))

    if not seeds:
        return []
    placed = place_all(
        np.stack([r for r, _, _ in seeds]), np.stack([c for _, c, _ in seeds]), ctx, np.array([t for _, _, t in seeds])
    )
    return _dedupe(list(placed))
