"""The one check every candidate goes through, generated or operator-adjusted: width, collision,
workspace and reach, with the measurements the score parts are made from.

Geometry helpers work in the gripper frame (``local`` = points expressed in the pose's frame).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.grasp import GraspCandidate
from manipulation.grasps import scoring
from manipulation.grasps.config import FloatArray, GraspPlannerConfig, Reachability
from manipulation.grasps.context import PlanningContext
from manipulation.gripper import BOX_NAMES, PandaGripper, lowest_corner_z


def to_local(points: FloatArray, pose: FloatArray) -> FloatArray:
    """World points in the gripper frame of ``pose``."""
    return (points - pose[:3, 3]) @ pose[:3, :3]


def pad_mask(local: FloatArray, gripper: PandaGripper) -> npt.NDArray[np.bool_]:
    """Points in the slab the finger pads sweep when they close."""
    lo, hi = gripper.pad_z_range()
    return (np.abs(local[:, 0]) <= gripper.finger_width / 2.0) & (local[:, 2] >= lo) & (local[:, 2] <= hi)


def between_pads(local: FloatArray, gripper: PandaGripper, wall_gap: float) -> npt.NDArray[np.bool_]:
    """Mask of the points the closing fingers squeeze: in the pad slab (``pad_mask``), in a
    stretch of material (points along the closing axis with gaps <= ``wall_gap``) that reaches
    into the fully open gripper (|y| < max_width / 2). Material beyond a gap outside the opening
    (the far wall of a mug grasped by its rim) is not between the pads; if it is in a finger's way
    the collision check says so."""
    slab = pad_mask(local, gripper)
    idx = np.flatnonzero(slab)
    if len(idx) == 0:
        return slab
    y = local[idx, 1]
    order = np.argsort(y)
    ys = y[order]
    breaks = np.flatnonzero(np.diff(ys) > wall_gap).tolist()
    half = gripper.max_width / 2.0
    keep = np.zeros(len(ys), dtype=bool)
    for a, b in zip([0, *(i + 1 for i in breaks)], [*breaks, len(ys) - 1], strict=True):
        if ys[a] < half and ys[b] > -half:
            keep[a:b + 1] = True
    out = np.zeros(len(local), dtype=bool)
    out[idx[order[keep]]] = True
    return out


def inside_box(local: FloatArray, center: FloatArray, extents: FloatArray) -> npt.NDArray[np.bool_]:
    inside: npt.NDArray[np.bool_] = np.abs(local - center) <= extents / 2.0
    return np.asarray(inside.all(axis=1))


def box_distance(local: FloatArray, center: FloatArray, extents: FloatArray) -> FloatArray:
    return np.linalg.norm(np.maximum(np.abs(local - center) - extents / 2.0, 0.0), axis=1)


def counts_in_boxes(local: FloatArray, centres: FloatArray, halves: FloatArray) -> npt.NDArray[np.intp]:
    """(B,) how many of the points lie in each box (centres and half extents (B, 3)): what
    :func:`inside_box` counts, for every box in one pass over the points."""
    if len(local) == 0:
        return np.zeros(len(centres), dtype=np.intp)
    inside = (np.abs(local[:, None, :] - centres) <= halves).all(axis=2)
    counts: npt.NDArray[np.intp] = inside.sum(axis=0)
    return counts


def nearest_box_distance(local: FloatArray, centres: FloatArray, halves: FloatArray) -> float:
    """The smallest distance from any of the points to any of the boxes (0 inside one): the
    minimum of :func:`box_distance` over the boxes, in one pass."""
    gaps = np.maximum(np.abs(local[:, None, :] - centres) - halves, 0.0)
    return float(np.linalg.norm(gaps, axis=2).min())


def crop(points: FloatArray, center: FloatArray, radius: float) -> FloatArray:
    """The points within ``radius`` of ``center``."""
    if len(points) == 0:
        return points
    d = points - center
    return points[np.einsum("ij,ij->i", d, d) <= radius * radius]


def evaluate(
    pose: npt.ArrayLike,
    ctx: PlanningContext,
    reachability: Reachability | None,
    object_id: int | None,
    *,
    ask_reach: bool = True,
) -> GraspCandidate:
    """Check and score one pose. ``ask_reach``: ask the reachability callback (only when every
    geometric check passed); the planner asks later, within its budget."""
    pose = np.array(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError("grasp pose must be a finite 4x4 matrix")
    cfg, g = ctx.config, ctx.gripper
    origin = pose[:3, 3]
    reasons: list[str] = []

    # --- width: what lies between the finger pads -------------------------------------------
    obj_local = to_local(ctx.obj, pose)
    in_pads = between_pads(obj_local, g, cfg.wall_gap)
    pads = obj_local[in_pads]
    if len(pads) == 0:
        extent = needed = 0.0
        reasons.append("no object points between the finger pads: the grasp misses the object")
    else:
        extent = float(np.ptp(pads[:, 1]))
        needed = float(2.0 * np.abs(pads[:, 1]).max())
    limit = g.max_width - cfg.min_finger_gap
    if extent > limit:
        reasons.append(
            f"object is {extent * 100:.1f} cm across the closing axis; the gripper opens {g.max_width * 100:.1f} cm"
        )
    elif needed > limit:
        reasons.append(
            f"grasp is off-centre: the fingers would need {needed * 100:.1f} cm to clear the object; "
            f"the gripper opens {g.max_width * 100:.1f} cm"
        )
    width = g.clamp_width(needed + cfg.width_margin)

    # --- collision: target, scene, table (fingers at the opening they approach with) -------
    opening = g.clamp_width(max(width, g.max_width if cfg.approach_opening is None else cfg.approach_opening))
    radius = ctx.hand_radius(opening, cfg.approach_sweep) + cfg.clearance_distance
    scene_local = to_local(crop(ctx.scene, origin, radius), pose)
    target_local = obj_local
    if len(ctx.near_target):
        target_local = np.vstack([obj_local, to_local(crop(ctx.near_target, origin, radius), pose)])
    collided = False
    swept_centres, swept_halves = ctx.hand_boxes(opening, cfg.approach_sweep)
    in_target = counts_in_boxes(target_local, swept_centres, swept_halves)
    in_scene = counts_in_boxes(scene_local, swept_centres, swept_halves)
    for name, n_target, n_scene in zip(BOX_NAMES, in_target.tolist(), in_scene.tolist(), strict=True):
        if n_scene:
            reasons.append(f"{name} collides with another object ({n_scene} scene points inside)")
            collided = True
        if n_target:
            reasons.append(f"{name} collides with the target object ({n_target} of its points inside)")
            collided = True
    lowest = lowest_corner_z(pose, swept_centres, swept_halves) - ctx.table_height
    for name, low in zip(BOX_NAMES, lowest.tolist(), strict=True):
        if low < cfg.table_clearance:
            reasons.append(f"{name} hits the table (reaches {low * 100:+.1f} cm from the table top)")
            collided = True
    if collided:
        clearance = 0.0
    elif len(scene_local):
        clearance = scoring.clearance(nearest_box_distance(scene_local, *ctx.hand_boxes(opening, 0.0)), cfg)
    else:
        clearance = 1.0

    # --- workspace, reachability ---------------------------------------------------------------
    if cfg.workspace_min is not None and cfg.workspace_max is not None:
        lo, hi = np.asarray(cfg.workspace_min, float), np.asarray(cfg.workspace_max, float)
        if not ((origin >= lo) & (origin <= hi)).all():
            reasons.append(
                "grasp position ({:.2f}, {:.2f}, {:.2f}) is outside the workspace "
                "[{:.2f}, {:.2f}, {:.2f}]..[{:.2f}, {:.2f}, {:.2f}]".format(*origin, *lo, *hi)
            )
    reach = 1.0
    if ask_reach and not reasons and reachability is not None:
        ok, why = reachability(pose.copy())
        if not ok:
            reach = 0.0
            reasons.append(why or "unreachable")

    parts = {
        "antipodal": scoring.antipodal(pads, (ctx.normals[in_pads] @ pose[:3, :3])[:, 1], cfg),
        "width_fit": scoring.width_fit(needed, g, cfg),
        "contact_depth": scoring.contact_depth(pads, g, cfg),
        "clearance": clearance,
        "approach": scoring.approach(pose, cfg),
        "balance": scoring.balance(ctx.centroid, pose, cfg),
        "reach": reach,
    }
    return GraspCandidate(
        pose=pose,
        width=width,
        approach=scoring.approach_label(pose, cfg),
        score=scoring.total(parts, cfg),
        score_parts=parts,
        refusal="; ".join(reasons) if reasons else None,
        object_id=object_id,
    )


def with_reach(candidate: GraspCandidate, reachability: Reachability, cfg: GraspPlannerConfig) -> GraspCandidate:
    """Ask the reachability callback about a geometrically valid candidate; refused with its reason
    (and ``reach`` = 0) when the arm cannot get there."""
    ok, why = reachability(candidate.pose.copy())
    if ok:
        return candidate
    parts = dict(candidate.score_parts, reach=0.0)
    return GraspCandidate(
        pose=candidate.pose,
        width=candidate.width,
        approach=candidate.approach,
        score=scoring.total(parts, cfg),
        score_parts=parts,
        refusal=why or "unreachable",
        object_id=candidate.object_id,
    )
