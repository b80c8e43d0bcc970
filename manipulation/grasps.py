"""Grasp candidates for one object cloud: generate, check, score, rank.

Foundation-level planner (a later issue deepens it to antipodal sampling):

- **Top-down** grasps (approach (0, 0, -1)) at ``n_top_yaws`` yaw angles over 180 degrees, over the
  object's horizontal centroid, the first one closing across the object's narrowest horizontal
  direction (found by scanning 72 directions; robust where PCA is degenerate, e.g. a cube). The fingertips go ``contact_fraction * finger_depth`` below the
  object's top, but stay at least ``tip_table_clearance`` above the table.
- **Side** grasps: horizontal approach from ``n_side_directions`` directions (default 4: along and
  across the narrowest direction, both ways) toward the object's centre, at mid height (raised so the hand body clears the table), with the closing axis
  horizontal and/or vertical. The fingertips go ``contact_fraction * finger_depth`` past the
  object's near face.
- Every pose is re-centred along its closing axis on the object points between the finger pads.

Every candidate, generated or operator-adjusted (:func:`rescore`), is checked by one function:

width
    The object points between the finger pads (gripper |x| <= finger_width/2, z in [-finger_depth, 0])
    need an opening of ``2 * max|y|``. ``width`` = that + ``width_margin`` (capped at the gripper's
    maximum). Refused when the needed opening exceeds ``max_width - min_finger_gap``.
collision
    The finger and palm boxes with the fingers at the approach opening (``approach_opening``; default
    fully open, as the executor opens them), lengthened backwards by ``approach_sweep`` (the straight
    approach from the pre-grasp pose), must contain no point of the target cloud or the scene cloud,
    and no corner may come lower than ``table_height + table_clearance``.
workspace / reach
    The grasp position must lie in the configured box; the reachability callback (pose -> (ok,
    reason)), when given, must accept the pose.

Score parts (each in [0, 1], stored in ``candidate.score_parts``):

- ``width_fit``: 1 when the needed opening leaves ``comfortable_gap`` to spare, falling linearly to 0
  at ``min_finger_gap``.
- ``contact_depth``: the fraction of the finger pad length covered by the object, relative to
  ``contact_fraction`` (1 when the pads reach as deep as intended).
- ``clearance``: 0 on any collision, else the distance from the nearest non-target scene point to the
  finger/palm boxes over ``clearance_distance`` (capped at 1).
- ``approach``: 1 straight down, ``side_approach_score`` horizontal, lower from below.
- ``reach``: the callback's verdict (1 / 0), 1 without a callback.
- ``antipodal``: the object's narrowest extent (over horizontal directions for a horizontal closing
  axis, its height for a vertical one) over the extent between the pads: 1 when closing across the
  narrow side, lower across a long side or a diagonal.

``score`` is the weighted mean of the parts (``GraspPlannerConfig.weights``). Refused candidates keep
their score and their ``refusal`` reason(s) (joined with "; ", width first), and rank after the valid
ones so a GUI can show why they were refused.

``scene_points`` is the rest of the scene: other objects, and the table if wanted. It may or may not
contain the target's own points: scene points within ``target_exclusion_radius`` of the target cloud
are treated as the target (checked for collision, not counted in ``clearance``). The target cloud
itself is always collision-checked (a palm too deep, a finger landing on the object).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from manipulation.gripper import BOX_NAMES, PandaGripper, box_corners
from manipulation.types import GraspCandidate
from perception.geometry import rotation_about_z

FloatArray = npt.NDArray[np.float64]
Reachability = Callable[[np.ndarray], "tuple[bool, str]"]

SCORE_PARTS: tuple[str, ...] = ("width_fit", "contact_depth", "clearance", "approach", "reach", "antipodal")


@dataclass
class GraspPlannerConfig:
    """Knobs of :func:`plan_grasps` / :func:`rescore` (metres, radians)."""

    n_top_yaws: int = 8
    n_side_directions: int = 4
    side_closings: tuple[str, ...] = ("horizontal", "vertical")
    width_margin: float = 0.01
    min_finger_gap: float = 0.005
    comfortable_gap: float = 0.02
    contact_fraction: float = 0.8
    tip_table_clearance: float = 0.01
    table_clearance: float = 0.002
    side_palm_table_clearance: float = 0.01
    approach_sweep: float = 0.10
    #: Finger opening during the approach, for the collision check; None: fully open (max_width),
    #: which is what ``make_pick_plan`` plans by default. Never narrower than the grasp's width.
    approach_opening: float | None = None
    clearance_distance: float = 0.02
    target_exclusion_radius: float = 0.004
    side_approach_score: float = 0.8
    top_label_cos: float = 0.7
    #: Axis-aligned box the grasp position must lie in (world); None disables the check.
    workspace_min: tuple[float, float, float] | None = (-1.0, -1.0, -0.5)
    workspace_max: tuple[float, float, float] | None = (1.0, 1.0, 1.5)
    weights: dict[str, float] = field(
        default_factory=lambda: {
            "width_fit": 1.0,
            "contact_depth": 1.0,
            "clearance": 1.0,
            "approach": 0.5,
            "reach": 1.0,
            "antipodal": 1.0,
        }
    )


@dataclass
class _Context:
    obj: FloatArray
    scene: FloatArray  # non-target scene points
    near_target: FloatArray  # scene points within target_exclusion_radius of the target
    table_height: float
    gripper: PandaGripper
    reachability: Reachability | None
    config: GraspPlannerConfig
    min_horizontal_extent: float
    narrow_angle: float  # direction (radians about +Z) of the object's smallest horizontal extent
    vertical_extent: float
    object_id: int | None


def _as_points(points: npt.ArrayLike | None, name: str) -> FloatArray:
    if points is None:
        return np.zeros((0, 3))
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {arr.shape}")
    return arr[np.isfinite(arr).all(axis=1)]


def _make_context(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None,
    reachability: Reachability | None,
    config: GraspPlannerConfig | None,
    object_id: int | None,
) -> _Context:
    config = config or GraspPlannerConfig()
    gripper = gripper or PandaGripper()
    obj = _as_points(object_points, "object_points")
    if len(obj) == 0:
        raise ValueError("object_points is empty: there is nothing to grasp")
    scene = _as_points(scene_points, "scene_points")
    near_target = np.zeros((0, 3))
    r = config.target_exclusion_radius
    if len(scene) and r > 0:
        lo, hi = obj.min(axis=0) - r, obj.max(axis=0) + r
        in_box = np.flatnonzero(((scene >= lo) & (scene <= hi)).all(axis=1))
        if len(in_box):
            dist, _ = cKDTree(obj).query(scene[in_box], k=1, distance_upper_bound=r)
            near = in_box[np.isfinite(dist)]
            if len(near):
                keep = np.ones(len(scene), dtype=bool)
                keep[near] = False
                near_target = scene[near]
                scene = scene[keep]
    angles = np.linspace(0.0, np.pi, 72, endpoint=False)
    dirs = np.stack([np.cos(angles), np.sin(angles)])
    proj = obj[:, :2] @ dirs
    spans = proj.max(axis=0) - proj.min(axis=0)
    narrow = int(np.argmin(spans))
    return _Context(
        obj=obj,
        scene=scene,
        near_target=near_target,
        table_height=float(table_height),
        gripper=gripper,
        reachability=reachability,
        config=config,
        min_horizontal_extent=float(spans[narrow]),
        narrow_angle=float(angles[narrow]),
        vertical_extent=float(np.ptp(obj[:, 2])),
        object_id=object_id,
    )


def _to_local(points: FloatArray, pose: FloatArray) -> FloatArray:
    return (points - pose[:3, 3]) @ pose[:3, :3]


def _pad_mask(local: FloatArray, gripper: PandaGripper) -> npt.NDArray[np.bool_]:
    return (
        (np.abs(local[:, 0]) <= gripper.finger_width / 2.0)
        & (local[:, 2] >= -gripper.finger_depth)
        & (local[:, 2] <= 0.0)
    )


def _inside_box(local: FloatArray, center: FloatArray, extents: FloatArray) -> npt.NDArray[np.bool_]:
    return (np.abs(local - center) <= extents / 2.0).all(axis=1)


def _box_distance(local: FloatArray, center: FloatArray, extents: FloatArray) -> FloatArray:
    return np.linalg.norm(np.maximum(np.abs(local - center) - extents / 2.0, 0.0), axis=1)


def _crop(points: FloatArray, center: FloatArray, radius: float) -> FloatArray:
    if len(points) == 0:
        return points
    d = points - center
    return points[np.einsum("ij,ij->i", d, d) <= radius * radius]


def _approach_label(pose: FloatArray, config: GraspPlannerConfig) -> str:
    return "top" if -pose[2, 2] >= config.top_label_cos else "side"


def _evaluate(pose: npt.ArrayLike, ctx: _Context) -> GraspCandidate:
    pose = np.array(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError("grasp pose must be a finite 4x4 matrix")
    cfg, g = ctx.config, ctx.gripper
    origin = pose[:3, 3]
    reasons: list[str] = []

    # --- width: what lies between the finger pads -------------------------------------------
    obj_local = _to_local(ctx.obj, pose)
    pads = obj_local[_pad_mask(obj_local, g)]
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
    span = max(cfg.comfortable_gap - cfg.min_finger_gap, 1e-9)
    width_fit = float(np.clip((g.max_width - needed - cfg.min_finger_gap) / span, 0.0, 1.0))
    if len(pads):
        covered = float(np.ptp(np.clip(pads[:, 2], -g.finger_depth, 0.0)))
        contact_depth = float(np.clip(covered / (cfg.contact_fraction * g.finger_depth), 0.0, 1.0))
    else:
        contact_depth = 0.0

    # --- collision: target, scene, table (fingers at the opening they approach with) -------
    opening = g.clamp_width(max(width, g.max_width if cfg.approach_opening is None else cfg.approach_opening))
    radius = g.bounding_radius(opening, cfg.approach_sweep) + cfg.clearance_distance
    scene_local = _to_local(_crop(ctx.scene, origin, radius), pose)
    target_local = obj_local
    if len(ctx.near_target):
        target_local = np.vstack([obj_local, _to_local(_crop(ctx.near_target, origin, radius), pose)])
    collided = False
    swept = g.local_boxes(opening, cfg.approach_sweep)
    for name, (center, extents) in zip(BOX_NAMES, swept):
        n_target = int(_inside_box(target_local, center, extents).sum())
        n_scene = int(_inside_box(scene_local, center, extents).sum()) if len(scene_local) else 0
        if n_scene:
            reasons.append(f"{name} collides with another object ({n_scene} scene points inside)")
            collided = True
        if n_target:
            reasons.append(f"{name} collides with the target object ({n_target} of its points inside)")
            collided = True
    for name, box in zip(BOX_NAMES, g.finger_boxes(pose, opening, cfg.approach_sweep)):
        low = float(box_corners(*box)[:, 2].min()) - ctx.table_height
        if low < cfg.table_clearance:
            reasons.append(f"{name} hits the table (reaches {low * 100:+.1f} cm from the table top)")
            collided = True
    if collided:
        clearance = 0.0
    elif len(scene_local):
        nearest = min(float(_box_distance(scene_local, c, e).min()) for c, e in g.local_boxes(opening))
        clearance = float(np.clip(nearest / cfg.clearance_distance, 0.0, 1.0))
    else:
        clearance = 1.0

    # --- approach direction, antipodal-ish alignment ----------------------------------------
    down = float(-pose[2, 2])
    s = cfg.side_approach_score
    approach = float(np.clip(s + (1.0 - s) * down if down >= 0 else s * (1.0 + down), 0.0, 1.0))
    closing_vertical = abs(float(pose[2, 1])) >= cfg.top_label_cos
    reference = ctx.vertical_extent if closing_vertical else ctx.min_horizontal_extent
    antipodal = float(np.clip(reference / extent, 0.0, 1.0)) if extent > 1e-6 else 0.0

    # --- workspace, reachability ---------------------------------------------------------------
    if cfg.workspace_min is not None and cfg.workspace_max is not None:
        lo, hi = np.asarray(cfg.workspace_min, float), np.asarray(cfg.workspace_max, float)
        if not ((origin >= lo) & (origin <= hi)).all():
            reasons.append(
                "grasp position ({:.2f}, {:.2f}, {:.2f}) is outside the workspace "
                "[{:.2f}, {:.2f}, {:.2f}]..[{:.2f}, {:.2f}, {:.2f}]".format(*origin, *lo, *hi)
            )
    reach = 1.0
    if ctx.reachability is not None:
        ok, why = ctx.reachability(pose.copy())
        if not ok:
            reach = 0.0
            reasons.append(why or "unreachable")

    parts = {
        "width_fit": width_fit,
        "contact_depth": contact_depth,
        "clearance": clearance,
        "approach": approach,
        "reach": reach,
        "antipodal": antipodal,
    }
    total_w = sum(cfg.weights.get(k, 0.0) for k in parts)
    score = sum(cfg.weights.get(k, 0.0) * v for k, v in parts.items()) / total_w if total_w > 0 else 0.0
    return GraspCandidate(
        pose=pose,
        width=width,
        approach=_approach_label(pose, cfg),
        score=float(score),
        score_parts=parts,
        refusal="; ".join(reasons) if reasons else None,
        object_id=ctx.object_id,
    )


def _top_rotation(yaw: float) -> FloatArray:
    """Approach straight down, closing axis at ``yaw`` in the horizontal plane."""
    rz = rotation_about_z(yaw)
    closing = rz[:, 0]
    approach = np.array([0.0, 0.0, -1.0])
    return np.column_stack([np.cross(closing, approach), closing, approach])


def _side_rotation(direction: float, closing: str) -> FloatArray:
    """Horizontal approach along ``direction`` (radians about +Z), closing horizontal or vertical."""
    approach = np.array([np.cos(direction), np.sin(direction), 0.0])
    if closing == "horizontal":
        y = np.array([-np.sin(direction), np.cos(direction), 0.0])
    elif closing == "vertical":
        y = np.array([0.0, 0.0, 1.0])
    else:
        raise ValueError(f"side closing must be 'horizontal' or 'vertical', not {closing!r}")
    return np.column_stack([np.cross(y, approach), y, approach])


def _place(rotation: FloatArray, center: FloatArray, ctx: _Context, min_tip_z: float | None) -> FloatArray:
    """Pose with the tips ``contact_fraction * finger_depth`` past the object's entry face, centred."""
    g, cfg = ctx.gripper, ctx.config
    pose = np.eye(4)
    pose[:3, :3] = rotation
    pose[:3, 3] = center
    local = _to_local(ctx.obj, pose)
    lane = np.abs(local[:, 0]) <= g.finger_width / 2.0
    entry = float(local[lane, 2].min()) if lane.any() else float(local[:, 2].min())
    pose[:3, 3] = center + rotation[:, 2] * (entry + cfg.contact_fraction * g.finger_depth)
    if min_tip_z is not None and pose[2, 3] < min_tip_z:
        pose[:3, 3] += rotation[:, 2] * ((min_tip_z - pose[2, 3]) / rotation[2, 2])
    local = _to_local(ctx.obj, pose)
    pads = local[_pad_mask(local, g)]
    if len(pads):
        pose[:3, 3] += rotation[:, 1] * (pads[:, 1].min() + pads[:, 1].max()) / 2.0
    return pose


def _rank(candidates: list[GraspCandidate]) -> list[GraspCandidate]:
    return sorted(candidates, key=lambda c: (c.refusal is not None, -c.score))


def plan_grasps(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None = None,
    reachability: Reachability | None = None,
    config: GraspPlannerConfig | None = None,
    *,
    object_id: int | None = None,
) -> list[GraspCandidate]:
    """Ranked grasp candidates (valid first, best score first; refused ones after, with reasons).

    object_points: (N, 3) world-frame cloud of the target. scene_points: (M, 3) world-frame cloud of the
    rest of the scene (may include the target's points; see the module docstring). table_height: world z
    of the table top. reachability: optional ``pose (4x4) -> (ok, reason)``.
    """
    ctx = _make_context(object_points, scene_points, table_height, gripper, reachability, config, object_id)
    cfg, g = ctx.config, ctx.gripper
    obj = ctx.obj
    centroid = obj.mean(axis=0)
    top, bottom = float(obj[:, 2].max()), float(obj[:, 2].min())
    candidates: list[GraspCandidate] = []

    min_tip = ctx.table_height + cfg.tip_table_clearance
    base = ctx.narrow_angle
    for yaw in base + np.linspace(0.0, np.pi, max(cfg.n_top_yaws, 0), endpoint=False):
        center = np.array([centroid[0], centroid[1], top])
        candidates.append(_evaluate(_place(_top_rotation(yaw), center, ctx, min_tip), ctx))

    mid = (top + bottom) / 2.0
    for direction in base + np.linspace(0.0, 2.0 * np.pi, max(cfg.n_side_directions, 0), endpoint=False):
        for closing in cfg.side_closings:
            if closing == "horizontal":
                # the hand body (palm_thickness tall here) must clear the table
                floor = ctx.table_height + g.palm_thickness / 2.0 + cfg.side_palm_table_clearance
                height = min(max(mid, floor), top - 0.005)
            else:
                height = mid
            rotation = _side_rotation(direction, closing)
            center = np.array([centroid[0], centroid[1], height])
            candidates.append(_evaluate(_place(rotation, center, ctx, None), ctx))
    return _rank(candidates)


def rescore(
    pose: npt.ArrayLike,
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None = None,
    reachability: Reachability | None = None,
    config: GraspPlannerConfig | None = None,
    *,
    object_id: int | None = None,
) -> GraspCandidate:
    """Check and score any grasp pose (e.g. one the operator dragged) exactly as plan_grasps does.

    The width is recomputed from the object points between the pads at this pose.
    """
    ctx = _make_context(object_points, scene_points, table_height, gripper, reachability, config, object_id)
    return _evaluate(pose, ctx)
