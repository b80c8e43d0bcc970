"""The one check every candidate goes through, generated or operator-adjusted: width, collision,
workspace and reach, with the measurements the score parts are made from.

Geometry helpers work in the gripper frame (``local`` = points expressed in the pose's frame).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from core.grasp import GraspCandidate
from manipulation.grasps import scoring
from manipulation.grasps.config import FloatArray, GraspPlannerConfig, Reachability
from manipulation.grasps.context import PlanningContext
from manipulation.gripper import BOX_NAMES, PandaGripper, lowest_corner_z

BOUNDS_SLACK_M = 1e-6
"""How much wider than the hand's boxes the first, coarse test of :func:`evaluate_many` is."""


def to_local(points: FloatArray, pose: FloatArray) -> FloatArray:
    """World points (N, 3) in the gripper frame of ``pose``: (N, 3) for one (4, 4) pose, (P, N, 3)
    for (P, 4, 4) poses."""
    return (points - pose[..., None, :3, 3]) @ pose[..., :3, :3]


def pad_mask(local: FloatArray, gripper: PandaGripper) -> npt.NDArray[np.bool_]:
    """Points (..., 3, in the gripper frame) in the slab the finger pads sweep when they close."""
    lo, hi = gripper.pad_z_range()
    return (np.abs(local[..., 0]) <= gripper.finger_width / 2.0) & (local[..., 2] >= lo) & (local[..., 2] <= hi)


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


def pads_y_range(local: FloatArray, gripper: PandaGripper, wall_gap: float) -> tuple[FloatArray, FloatArray]:
    """(P,) lowest and highest closing-axis coordinate of the points :func:`between_pads` keeps, for
    (P, N, 3) clouds at once (inf and -inf where it keeps none): the same stretches of material."""
    ys = np.sort(np.where(pad_mask(local, gripper), local[:, :, 1], np.inf), axis=1)  # the slab's points first
    valid = np.isfinite(ys)
    with np.errstate(invalid="ignore"):  # inf - inf past the slab's points: not a break, and not kept
        gap = np.diff(ys, axis=1) > wall_gap
    n = ys.shape[1]
    index = np.broadcast_to(np.arange(n), ys.shape)
    starts = np.concatenate([np.ones((len(ys), 1), dtype=bool), gap], axis=1)
    ends = np.concatenate([gap, np.ones((len(ys), 1), dtype=bool)], axis=1)
    first = np.maximum.accumulate(np.where(starts, index, 0), axis=1)  # each point's stretch: first point
    last = np.flip(np.minimum.accumulate(np.flip(np.where(ends, index, n - 1), axis=1), axis=1), axis=1)
    half = gripper.max_width / 2.0
    keep = valid & (np.take_along_axis(ys, first, axis=1) < half) & (np.take_along_axis(ys, last, axis=1) > -half)
    return np.where(keep, ys, np.inf).min(axis=1), np.where(keep, ys, -np.inf).max(axis=1)


@dataclass(frozen=True)
class _WidthCheck:
    """What lies between the finger pads of one pose, and the width it asks for."""

    in_pads: npt.NDArray[np.bool_]
    pads: FloatArray
    needed: float
    width: float
    reasons: list[str]


def _width_check(pose: FloatArray, ctx: PlanningContext) -> _WidthCheck:
    cfg, g = ctx.config, ctx.gripper
    reasons: list[str] = []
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
    return _WidthCheck(in_pads, pads, needed, g.clamp_width(needed + cfg.width_margin), reasons)


@dataclass(frozen=True)
class _HandContacts:
    """The hand's boxes against the cloud at a batch of poses (one row per pose, one column per box)."""

    in_target: npt.NDArray[np.intp]
    in_scene: npt.NDArray[np.intp]
    lowest: FloatArray
    """World z of each box's lowest corner, less the table height."""
    nearest_scene: FloatArray | None
    """Distance from the nearest scene point to the hand (boxes without the sweep); inf: none within
    ``clearance_distance``; None: no scene."""


def _hand_contacts(poses: FloatArray, opening: float, ctx: PlanningContext) -> _HandContacts:
    """The collision and clearance measurements of :func:`evaluate` for (P, 4, 4) poses at one
    opening, in one batched pass. Each point is first tested against the box around all of the
    hand's boxes (grown by ``clearance_distance`` for the clearance): only the few inside it are
    tested box by box, and a point beyond that distance leaves the clearance score full."""
    cfg = ctx.config
    n_poses = len(poses)
    centres, halves = ctx.hand_boxes(opening, cfg.approach_sweep)

    def near(points_local: FloatArray, box_centres: FloatArray, box_halves: FloatArray,
             grow: float) -> tuple[npt.NDArray[np.intp], FloatArray]:
        """(pose index, local point) of the points within ``grow`` of the boxes' bounding box."""
        # a hair wider than the boxes, so rounding at a face never drops a point the box test keeps
        lo = (box_centres - box_halves).min(axis=0) - grow - BOUNDS_SLACK_M
        hi = (box_centres + box_halves).max(axis=0) + grow + BOUNDS_SLACK_M
        pose_index, point_index = np.nonzero(((points_local >= lo) & (points_local <= hi)).all(axis=2))
        return pose_index, points_local[pose_index, point_index]

    def counts(points_local: FloatArray) -> npt.NDArray[np.intp]:
        pose_index, candidates = near(points_local, centres, halves, 0.0)
        inside = (np.abs(candidates[:, None, :] - centres) <= halves).all(axis=2)
        counted = np.zeros((n_poses, len(centres)), dtype=np.intp)
        np.add.at(counted, pose_index, inside.astype(np.intp))
        return counted

    target = ctx.obj if not len(ctx.near_target) else np.vstack([ctx.obj, ctx.near_target])
    in_target = counts(to_local(target, poses))
    nearest: FloatArray | None = None
    if len(ctx.scene):
        scene_local = to_local(ctx.scene, poses)
        in_scene = counts(scene_local)
        plain_centres, plain_halves = ctx.hand_boxes(opening, 0.0)
        pose_index, candidates = near(scene_local, plain_centres, plain_halves, cfg.clearance_distance)
        nearest = np.full(n_poses, np.inf)
        if len(pose_index):
            gaps = np.maximum(np.abs(candidates[:, None, :] - plain_centres) - plain_halves, 0.0)
            np.minimum.at(nearest, pose_index, np.linalg.norm(gaps, axis=2).min(axis=1))
    else:
        in_scene = np.zeros_like(in_target)
    lowest = lowest_corner_z(poses, centres, halves) - ctx.table_height
    return _HandContacts(in_target, in_scene, lowest, nearest)


def evaluate_many(
    poses: Sequence[npt.ArrayLike],
    ctx: PlanningContext,
    reachability: Reachability | None,
    object_id: int | None,
    *,
    ask_reach: bool = True,
) -> list[GraspCandidate]:
    """Check and score each pose (see :func:`evaluate`); the hand's boxes are tested against the
    cloud for all of them in one batched pass."""
    cfg, g = ctx.config, ctx.gripper
    checked = []
    for p in poses:
        pose = np.array(p, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise ValueError("grasp pose must be a finite 4x4 matrix")
        checked.append(pose)
    if not checked:
        return []
    widths = [_width_check(pose, ctx) for pose in checked]
    # the fingers approach at this opening (the fully open hand unless the settings fix one)
    openings = [
        g.clamp_width(max(w.width, g.max_width if cfg.approach_opening is None else cfg.approach_opening))
        for w in widths
    ]
    contacts: dict[float, tuple[list[int], _HandContacts]] = {}
    for opening in dict.fromkeys(openings):
        rows = [i for i, o in enumerate(openings) if o == opening]
        contacts[opening] = (rows, _hand_contacts(np.stack([checked[i] for i in rows]), opening, ctx))
    row_of = {i: (opening, k) for opening, (rows, _) in contacts.items() for k, i in enumerate(rows)}

    out = []
    for i, (pose, width) in enumerate(zip(checked, widths, strict=True)):
        opening, k = row_of[i]
        hand = contacts[opening][1]
        origin = pose[:3, 3]
        reasons = list(width.reasons)
        collided = False
        for name, n_target, n_scene in zip(BOX_NAMES, hand.in_target[k].tolist(), hand.in_scene[k].tolist(), strict=True):
            if n_scene:
                reasons.append(f"{name} collides with another object ({n_scene} scene points inside)")
                collided = True
            if n_target:
                reasons.append(f"{name} collides with the target object ({n_target} of its points inside)")
                collided = True
        for name, low in zip(BOX_NAMES, hand.lowest[k].tolist(), strict=True):
            if low < cfg.table_clearance:
                reasons.append(f"{name} hits the table (reaches {low * 100:+.1f} cm from the table top)")
                collided = True
        if collided:
            clearance = 0.0
        elif hand.nearest_scene is not None:
            clearance = scoring.clearance(float(hand.nearest_scene[k]), cfg)
        else:
            clearance = 1.0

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
            "antipodal": scoring.antipodal(width.pads, (ctx.normals[width.in_pads] @ pose[:3, :3])[:, 1], cfg),
            "width_fit": scoring.width_fit(width.needed, g, cfg),
            "contact_depth": scoring.contact_depth(width.pads, g, cfg),
            "clearance": clearance,
            "approach": scoring.approach(pose, cfg),
            "balance": scoring.balance(ctx.centroid, pose, cfg),
            "reach": reach,
        }
        out.append(GraspCandidate(
            pose=pose,
            width=width.width,
            approach=scoring.approach_label(pose, cfg),
            score=scoring.total(parts, cfg),
            score_parts=parts,
            refusal="; ".join(reasons) if reasons else None,
            object_id=object_id,
        ))
    return out


def evaluate(
    pose: npt.ArrayLike,
    ctx: PlanningContext,
    reachability: Reachability | None,
    object_id: int | None,
    *,
    ask_reach: bool = True,
) -> GraspCandidate:
    """Check and score one pose: width (what lies between the pads), collision of the hand's boxes
    swept along the approach with the target, the scene and the table, clearance, workspace and,
    with ``ask_reach``, reach (asked only when every geometric check passed; the planner asks
    later, within its budget)."""
    return evaluate_many([pose], ctx, reachability, object_id, ask_reach=ask_reach)[0]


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
