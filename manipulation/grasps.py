"""Grasp candidates for one object cloud: generate, check, score, rank.

Generation (all poses in the gripper frame of ``core.geometry``: +Z approach, +Y closing):

- **Antipodal pairs from the cloud's normals.** The object cloud is voxelised (``voxel_size``) and
  its normals estimated with open3d (oriented toward ``viewpoint`` when given, else away from the
  centroid). Up to ``n_antipodal`` side-facing surface points (spread by farthest-point sampling)
  each define a closing line along their (horizontalised) normal; the object points in that line's
  finger lane give the contiguous stretch of material through the point (a gap wider than
  ``wall_gap`` ends it, so a mug wall or handle is taken on its own, not across the hollow body);
  the grasp centre is the middle of that stretch. Each pair gets a top-down approach and
  (``antipodal_side``) the two horizontal approaches perpendicular to the closing line.
- **Top-down** grasps over the horizontal centroid at ``n_top_yaws`` yaws over 180 degrees, the
  first closing across the object's narrowest horizontal direction.
- **Side** grasps from ``n_side_directions`` horizontal directions, closing horizontal and/or
  vertical (the seed's shape-class idea, kept as extra candidates).
- Every pose is placed so the fingertips go ``contact_fraction * finger_depth`` past the object's
  entry face (never lower than ``tip_table_clearance`` above the table) and re-centred along its
  closing axis on the object points between the finger pads. Near-duplicates are dropped.
  (The fingertips are ``PandaGripper.tip_offset`` beyond the pose's origin.)

Every candidate, generated or operator-adjusted (:func:`rescore`), is checked by one function:

width
    The object points between the finger pads (gripper |x| <= finger_width/2, z within
    ``PandaGripper.pad_z_range()``, in a stretch of material that reaches into the open gripper:
    a mug's far wall beyond the hollow is not between the pads of a rim grasp)
    need an opening of ``2 * max|y|``. ``width`` = that + ``width_margin`` (capped at the gripper's
    maximum). Refused when the needed opening exceeds ``max_width - min_finger_gap``.
collision
    The finger and palm boxes of :class:`PandaGripper` with the fingers at the approach opening
    (``approach_opening``; default fully open, as the executor opens them), lengthened backwards by
    ``approach_sweep`` (the straight approach from the pre-grasp pose), must contain no point of the
    target cloud or of the rest of the scene, and no corner may come lower than
    ``table_height + table_clearance`` (the table is checked as a plane; scene points within
    ``table_points_margin`` of it are the table itself and are left to that check).
workspace / reach
    The grasp position must lie in the configured box; then the reachability callback
    (pose -> (ok, reason); in the sim, ``PandaArm.reachability_check``: IK converges to the pose
    within joint limits, directly or turned 180 degrees about the approach, and the arm keeps 1 cm
    from the table and the tray there and at the pre-grasp pose) must accept it. The callback is asked only for candidates that passed every
    geometric check, best first, until ``enough_reachable`` were accepted, at most
    ``max_reach_checks`` times per approach label (so a row of unreachable top-down grasps still
    leaves the side grasps a chance); the geometrically valid candidates not asked are not
    returned. This bounds the IK cost of a plan (a few calls, typically three).

Score parts (each in [0, 1], stored in ``candidate.score_parts``; ``SCORE_PARTS`` lists them):

- ``antipodal``: for each jaw, the object points in its contact zone (within ``contact_zone`` of
  the outermost point on that side, between the pads) and their normals: the mean of each normal's
  alignment |cos| with the closing axis, mapped 1 (parallel) .. 0 (60 degrees off), averaged over
  the jaws. A jaw whose zone holds no normal that faces along the closing axis at all (|cos| < 0.3:
  that side of the object was not seen by the camera, only the rim of the face next to it) is left
  out; with no jaw seen the part is 0.5. It is a score, not a refusal: a friction-cone refusal (best
  contact normals within atan(0.5) of the closing axis) was tried and refused thin objects
  (dominoes, whose 1 cm side faces carry edge-blended normals) and small balls that physics picks
  without trouble.
- ``width_fit``: 1 when the needed opening leaves ``comfortable_gap`` to spare, falling linearly to 0
  at ``min_finger_gap``.
- ``contact_depth``: the fraction of the finger pad length covered by the object, relative to
  ``contact_fraction`` (1 when the pads reach as deep as intended).
- ``clearance``: 0 on any collision, else the distance from the nearest non-target scene point to the
  finger/palm boxes over ``clearance_distance`` (capped at 1).
- ``approach``: 1 straight down, ``side_approach_score`` horizontal, lower from below.
- ``balance``: how close the object's centroid is to the closing line (the lever arm of gravity about
  the closing axis, over ``balance_distance``): an off-centre grasp twists out of the fingers on
  the lift.
- ``reach``: the callback's verdict (1 / 0); 1 without a callback and for candidates the geometric
  checks already refused (they are not asked).

``score`` is the weighted mean of the parts (``GraspPlannerConfig.weights``). Refused candidates keep
their score and their ``refusal`` reason(s) (joined with "; ", width first), and rank after the valid
ones so a GUI can show why they were refused.

``scene_points`` is the rest of the scene: other objects, and the table if wanted. It may or may not
contain the target's own points: scene points within ``target_exclusion_radius`` of the target cloud
are treated as the target (checked for collision, not counted in ``clearance``). The target cloud
itself is always collision-checked (a palm too deep, a finger landing on the object).

:func:`rescore` re-checks one pose against the same context; the context (voxelised cloud, normals,
cropped scene) of the last call is cached, keyed on the input arrays' contents, so re-scoring while
dragging costs one evaluation (about a millisecond plus one reachability call).
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from manipulation.gripper import BOX_NAMES, PandaGripper, box_corners
from core.grasp import GraspCandidate
from core.geometry import rotation_about_z

FloatArray = npt.NDArray[np.float64]
Reachability = Callable[[np.ndarray], "tuple[bool, str]"]

SCORE_PARTS: tuple[str, ...] = (
    "antipodal",
    "width_fit",
    "contact_depth",
    "clearance",
    "approach",
    "balance",
    "reach",
)


@dataclass
class GraspPlannerConfig:
    """Knobs of :func:`plan_grasps` / :func:`rescore` (metres, radians)."""

    n_antipodal: int = 16
    antipodal_side: bool = True
    n_top_yaws: int = 8
    n_side_directions: int = 4
    side_closings: tuple[str, ...] = ("horizontal", "vertical")
    voxel_size: float = 0.0025
    normal_radius: float = 0.012
    normal_max_nn: int = 24
    contact_zone: float = 0.004
    wall_gap: float = 0.008
    width_margin: float = 0.01
    min_finger_gap: float = 0.005
    comfortable_gap: float = 0.02
    contact_fraction: float = 0.8
    tip_table_clearance: float = 0.003
    table_clearance: float = 0.002
    table_points_margin: float = 0.005
    side_palm_table_clearance: float = 0.01
    approach_sweep: float = 0.10
    #: Finger opening during the approach, for the collision check; None: fully open (max_width),
    #: which is what ``make_pick_plan`` plans by default. Never narrower than the grasp's width.
    approach_opening: float | None = None
    clearance_distance: float = 0.02
    balance_distance: float = 0.05
    target_exclusion_radius: float = 0.004
    side_approach_score: float = 0.4
    top_label_cos: float = 0.7
    #: Reachability callbacks per plan and approach label ('top' / 'side'), best geometric
    #: candidates first; None: no limit.
    max_reach_checks: int | None = 8
    #: Stop asking once this many candidates were found reachable (None: ask within the budget).
    enough_reachable: int | None = 3
    #: Axis-aligned box the grasp position must lie in (world); None disables the check.
    workspace_min: tuple[float, float, float] | None = (-1.0, -1.0, -0.5)
    workspace_max: tuple[float, float, float] | None = (1.0, 1.0, 1.5)
    weights: dict[str, float] = field(
        default_factory=lambda: {
            "antipodal": 1.0,
            "width_fit": 1.0,
            "contact_depth": 1.0,
            "clearance": 1.0,
            "approach": 1.0,
            "balance": 0.5,
            "reach": 1.0,
        }
    )


@dataclass
class _Context:
    obj: FloatArray  # voxelised target cloud
    normals: FloatArray  # unit normals of ``obj``
    centroid: FloatArray
    scene: FloatArray  # non-target scene points near the target (table surface points removed)
    near_target: FloatArray  # scene points within target_exclusion_radius of the target
    table_height: float
    gripper: PandaGripper
    reachability: Reachability | None
    config: GraspPlannerConfig
    min_horizontal_extent: float
    narrow_angle: float  # direction (radians about +Z) of the object's smallest horizontal extent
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


def estimate_normals(
    points: FloatArray, config: GraspPlannerConfig, viewpoint: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """(voxelised points, unit normals) of a cloud, with open3d. Normals face ``viewpoint`` when
    given (the camera: every observed surface faces it), else away from the centroid."""
    import open3d as o3d  # lazy: a 0.5 s import the console pays once, off the GUI thread

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if config.voxel_size > 0:
        pc = pc.voxel_down_sample(config.voxel_size)
    pts = np.asarray(pc.points, dtype=np.float64)
    if len(pts) < 3:
        normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
        return pts, normals
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=config.normal_radius, max_nn=config.normal_max_nn))
    normals = np.asarray(pc.normals, dtype=np.float64)
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    if viewpoint is not None:
        toward = np.asarray(viewpoint, dtype=np.float64).reshape(3) - pts
    else:
        toward = pts - pts.mean(axis=0)
    flip = np.einsum("ij,ij->i", normals, toward) < 0
    normals[flip] *= -1.0
    return pts, normals


def _make_context(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper | None,
    reachability: Reachability | None,
    config: GraspPlannerConfig | None,
    object_id: int | None,
    viewpoint: npt.ArrayLike | None,
) -> _Context:
    config = config or GraspPlannerConfig()
    gripper = gripper or PandaGripper()
    raw = _as_points(object_points, "object_points")
    if len(raw) == 0:
        raise ValueError("object_points is empty: there is nothing to grasp")
    obj, normals = estimate_normals(raw, config, viewpoint)
    centroid = obj.mean(axis=0)
    scene = _as_points(scene_points, "scene_points")
    # Only the scene near the target can touch the hand: crop once, here.
    if len(scene):
        reach = (
            float(np.linalg.norm(obj - centroid, axis=1).max())
            + gripper.bounding_radius(gripper.max_width, config.approach_sweep)
            + config.clearance_distance
        )
        d = scene - centroid
        keep = np.einsum("ij,ij->i", d, d) <= reach * reach
        keep &= scene[:, 2] > table_height + config.table_points_margin
        scene = scene[keep]
    near_target = np.zeros((0, 3))
    r = config.target_exclusion_radius
    if len(scene) and r > 0:
        lo, hi = raw.min(axis=0) - r, raw.max(axis=0) + r
        in_box = np.flatnonzero(((scene >= lo) & (scene <= hi)).all(axis=1))
        if len(in_box):
            dist, _ = cKDTree(raw).query(scene[in_box], k=1, distance_upper_bound=r)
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
        normals=normals,
        centroid=centroid,
        scene=scene,
        near_target=near_target,
        table_height=float(table_height),
        gripper=gripper,
        reachability=reachability,
        config=config,
        min_horizontal_extent=float(spans[narrow]),
        narrow_angle=float(angles[narrow]),
        object_id=object_id,
    )


_CACHE_LOCK = threading.Lock()
_CACHE: dict[str, object] = {}


def _fingerprint(*arrays: npt.ArrayLike | None) -> str:
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(arr.shape).encode())
        h.update(arr.tobytes())
    return h.hexdigest()


def _cached_context(
    object_points, scene_points, table_height, gripper, reachability, config, object_id, viewpoint
) -> _Context:
    """_make_context, reusing the last one when the inputs are the same (rescore while dragging)."""
    key = (
        _fingerprint(object_points, scene_points, viewpoint, np.array([float(table_height)])),
        id(gripper),
        id(config),
        repr(config),
        repr(gripper),
    )
    with _CACHE_LOCK:
        hit = _CACHE.get("key") == key
        ctx = _CACHE.get("ctx") if hit else None
    if isinstance(ctx, _Context):
        ctx = _Context(**{**ctx.__dict__, "reachability": reachability, "object_id": object_id})
        return ctx
    ctx = _make_context(object_points, scene_points, table_height, gripper, reachability, config, object_id, viewpoint)
    with _CACHE_LOCK:
        _CACHE["key"] = key
        _CACHE["ctx"] = ctx
    return ctx


def _to_local(points: FloatArray, pose: FloatArray) -> FloatArray:
    return (points - pose[:3, 3]) @ pose[:3, :3]


def _pad_mask(local: FloatArray, gripper: PandaGripper) -> npt.NDArray[np.bool_]:
    lo, hi = gripper.pad_z_range()
    return (np.abs(local[:, 0]) <= gripper.finger_width / 2.0) & (local[:, 2] >= lo) & (local[:, 2] <= hi)


def _between_pads(local: FloatArray, gripper: PandaGripper, wall_gap: float) -> npt.NDArray[np.bool_]:
    """Mask of the points the closing fingers squeeze: in the pad slab (``_pad_mask``), in a
    stretch of material (points along the closing axis with gaps <= ``wall_gap``) that reaches
    into the fully open gripper (|y| < max_width / 2). Material beyond a gap outside the opening
    (the far wall of a mug grasped by its rim) is not between the pads; if it is in a finger's way
    the collision check says so."""
    slab = _pad_mask(local, gripper)
    idx = np.flatnonzero(slab)
    if len(idx) == 0:
        return slab
    y = local[idx, 1]
    order = np.argsort(y)
    ys = y[order]
    breaks = np.flatnonzero(np.diff(ys) > wall_gap)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [len(ys) - 1]])
    half = gripper.max_width / 2.0
    keep = np.zeros(len(ys), dtype=bool)
    for a, b in zip(starts, ends):
        if ys[a] < half and ys[b] > -half:
            keep[a:b + 1] = True
    out = np.zeros(len(local), dtype=bool)
    out[idx[order[keep]]] = True
    return out


def _inside_box(local: FloatArray, center: FloatArray, extents: FloatArray) -> npt.NDArray[np.bool_]:
    return (np.abs(local - center) <= extents / 2.0).all(axis=1)


def _box_distance(local: FloatArray, center: FloatArray, extents: FloatArray) -> FloatArray:
    return np.linalg.norm(np.maximum(np.abs(local - center) - extents / 2.0, 0.0), axis=1)


_RADII: dict[tuple[PandaGripper, float, float], float] = {}


def _radius(g: PandaGripper, opening: float, sweep: float) -> float:
    key = (g, round(opening, 6), sweep)
    r = _RADII.get(key)
    if r is None:
        r = _RADII[key] = g.bounding_radius(opening, sweep)
        if len(_RADII) > 256:
            _RADII.clear()
    return r


def _crop(points: FloatArray, center: FloatArray, radius: float) -> FloatArray:
    if len(points) == 0:
        return points
    d = points - center
    return points[np.einsum("ij,ij->i", d, d) <= radius * radius]


def _approach_label(pose: FloatArray, config: GraspPlannerConfig) -> str:
    return "top" if -pose[2, 2] >= config.top_label_cos else "side"


def _antipodal_quality(pads: FloatArray, pad_normals: FloatArray, cfg: GraspPlannerConfig) -> tuple[float, float | None]:
    """(score, worst observed contact angle in degrees or None) -- see the module docstring.

    pads / pad_normals in the gripper frame."""
    if len(pads) == 0:
        return 0.0, None
    cos_zero = 0.5
    y = pads[:, 1]
    jaws, angles = [], []
    for zone in (y <= y.min() + cfg.contact_zone, y >= y.max() - cfg.contact_zone):
        align = np.abs(pad_normals[zone, 1])
        if len(align) == 0 or align.max() < 0.3:
            continue  # that face was not observed
        jaws.append(float(np.clip((align - cos_zero) / (1.0 - cos_zero), 0.0, 1.0).mean()))
        angles.append(float(np.degrees(np.arccos(np.clip(np.percentile(align, 90), 0.0, 1.0)))))
    if not jaws:
        return 0.5, None
    return float(np.mean(jaws)), max(angles)


def _evaluate(pose: npt.ArrayLike, ctx: _Context, ask_reach: bool = True) -> GraspCandidate:
    pose = np.array(pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise ValueError("grasp pose must be a finite 4x4 matrix")
    cfg, g = ctx.config, ctx.gripper
    origin = pose[:3, 3]
    reasons: list[str] = []

    # --- width: what lies between the finger pads -------------------------------------------
    obj_local = _to_local(ctx.obj, pose)
    in_pads = _between_pads(obj_local, g, cfg.wall_gap)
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
    span = max(cfg.comfortable_gap - cfg.min_finger_gap, 1e-9)
    width_fit = float(np.clip((g.max_width - needed - cfg.min_finger_gap) / span, 0.0, 1.0))
    if len(pads):
        covered = float(np.ptp(pads[:, 2]))
        contact_depth = float(np.clip(covered / (cfg.contact_fraction * g.finger_depth), 0.0, 1.0))
    else:
        contact_depth = 0.0
    antipodal, _contact_angle = _antipodal_quality(pads, ctx.normals[in_pads] @ pose[:3, :3], cfg)

    # --- collision: target, scene, table (fingers at the opening they approach with) -------
    opening = g.clamp_width(max(width, g.max_width if cfg.approach_opening is None else cfg.approach_opening))
    radius = _radius(g, opening, cfg.approach_sweep) + cfg.clearance_distance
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

    # --- approach direction, balance ------------------------------------------------------------
    down = float(-pose[2, 2])
    s = cfg.side_approach_score
    approach = float(np.clip(s + (1.0 - s) * down if down >= 0 else s * (1.0 + down), 0.0, 1.0))
    lever = float(abs(np.cross(ctx.centroid - origin, [0.0, 0.0, -1.0]) @ pose[:3, 1]))
    balance = float(np.clip(1.0 - lever / cfg.balance_distance, 0.0, 1.0)) if cfg.balance_distance > 0 else 1.0

    # --- workspace, reachability ---------------------------------------------------------------
    if cfg.workspace_min is not None and cfg.workspace_max is not None:
        lo, hi = np.asarray(cfg.workspace_min, float), np.asarray(cfg.workspace_max, float)
        if not ((origin >= lo) & (origin <= hi)).all():
            reasons.append(
                "grasp position ({:.2f}, {:.2f}, {:.2f}) is outside the workspace "
                "[{:.2f}, {:.2f}, {:.2f}]..[{:.2f}, {:.2f}, {:.2f}]".format(*origin, *lo, *hi)
            )
    reach = 1.0
    if ask_reach and not reasons and ctx.reachability is not None:
        ok, why = ctx.reachability(pose.copy())
        if not ok:
            reach = 0.0
            reasons.append(why or "unreachable")

    parts = {
        "antipodal": antipodal,
        "width_fit": width_fit,
        "contact_depth": contact_depth,
        "clearance": clearance,
        "approach": approach,
        "balance": balance,
        "reach": reach,
    }
    return GraspCandidate(
        pose=pose,
        width=width,
        approach=_approach_label(pose, cfg),
        score=_total(parts, cfg),
        score_parts=parts,
        refusal="; ".join(reasons) if reasons else None,
        object_id=ctx.object_id,
    )


def _total(parts: dict[str, float], cfg: GraspPlannerConfig) -> float:
    total_w = sum(cfg.weights.get(k, 0.0) for k in parts)
    return float(sum(cfg.weights.get(k, 0.0) * v for k, v in parts.items()) / total_w) if total_w > 0 else 0.0


def _with_reach(c: GraspCandidate, ctx: _Context) -> GraspCandidate:
    """Ask the reachability callback about a geometrically valid candidate."""
    assert ctx.reachability is not None
    ok, why = ctx.reachability(c.pose.copy())
    if ok:
        return c
    parts = dict(c.score_parts, reach=0.0)
    return GraspCandidate(pose=c.pose, width=c.width, approach=c.approach, score=_total(parts, ctx.config),
                          score_parts=parts, refusal=why or "unreachable", object_id=c.object_id)


def _rotation(closing: FloatArray, approach: FloatArray) -> FloatArray:
    y = closing / np.linalg.norm(closing)
    z = approach - (approach @ y) * y
    z /= np.linalg.norm(z)
    return np.column_stack([np.cross(y, z), y, z])


def _top_rotation(yaw: float) -> FloatArray:
    """Approach straight down, closing axis at ``yaw`` in the horizontal plane."""
    rz = rotation_about_z(yaw)
    return _rotation(rz[:, 0], np.array([0.0, 0.0, -1.0]))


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
    pose[:3, 3] = center + rotation[:, 2] * (entry + cfg.contact_fraction * g.finger_depth - g.tip_offset)
    tip_z = pose[2, 3] + rotation[2, 2] * g.tip_offset
    if min_tip_z is not None and tip_z < min_tip_z:
        pose[:3, 3] += rotation[:, 2] * ((min_tip_z - tip_z) / rotation[2, 2])
    local = _to_local(ctx.obj, pose)
    pads = local[_between_pads(local, g, cfg.wall_gap)]
    if len(pads):
        pose[:3, 3] += rotation[:, 1] * (pads[:, 1].min() + pads[:, 1].max()) / 2.0
    return pose


def _side_height(ctx: _Context, top: float, bottom: float, closing: str) -> float:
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


def _antipodal_centres(ctx: _Context) -> list[tuple[FloatArray, FloatArray]]:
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


def _generate(ctx: _Context) -> list[FloatArray]:
    cfg = ctx.config
    obj = ctx.obj
    top, bottom = float(obj[:, 2].max()), float(obj[:, 2].min())
    min_tip = ctx.table_height + cfg.tip_table_clearance
    poses: list[FloatArray] = []

    for centre, y in _antipodal_centres(ctx):
        poses.append(_place(_rotation(y, np.array([0.0, 0.0, -1.0])), np.array([centre[0], centre[1], top]), ctx, min_tip))
        if cfg.antipodal_side:
            side = np.cross([0.0, 0.0, 1.0], y)
            for a in (side, -side):
                rot = _rotation(y, a)
                height = _side_height(ctx, top, bottom, "horizontal")
                poses.append(_place(rot, np.array([centre[0], centre[1], height]), ctx, None))

    base = ctx.narrow_angle
    for yaw in base + np.linspace(0.0, np.pi, max(cfg.n_top_yaws, 0), endpoint=False):
        centre = np.array([ctx.centroid[0], ctx.centroid[1], top])
        poses.append(_place(_top_rotation(yaw), centre, ctx, min_tip))
    for direction in base + np.linspace(0.0, 2.0 * np.pi, max(cfg.n_side_directions, 0), endpoint=False):
        for closing in cfg.side_closings:
            centre = np.array([ctx.centroid[0], ctx.centroid[1], _side_height(ctx, top, bottom, closing)])
            poses.append(_place(_side_rotation(direction, closing), centre, ctx, None))

    return _dedupe(poses)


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
    viewpoint: npt.ArrayLike | None = None,
) -> list[GraspCandidate]:
    """Ranked grasp candidates (valid first, best score first; refused ones after, with reasons).

    object_points: (N, 3) world-frame cloud of the target. scene_points: (M, 3) world-frame cloud of the
    rest of the scene (may include the target's points; see the module docstring). table_height: world z
    of the table top. reachability: optional ``pose (4x4) -> (ok, reason)``. viewpoint: the camera
    position (world), to orient the normals; optional.
    """
    ctx = _cached_context(object_points, scene_points, table_height, gripper, reachability, config, object_id,
                          viewpoint)
    cfg = ctx.config
    candidates = _rank([_evaluate(pose, ctx, ask_reach=False) for pose in _generate(ctx)])
    if ctx.reachability is None:
        return candidates
    checked: list[GraspCandidate] = []
    refused: list[GraspCandidate] = []
    asked = {"top": 0, "side": 0}
    n_ok = 0
    for c in candidates:
        if c.refusal is not None:
            refused.append(c)
            continue
        if cfg.enough_reachable is not None and n_ok >= cfg.enough_reachable:
            continue
        if cfg.max_reach_checks is not None and asked.get(c.approach, 0) >= cfg.max_reach_checks:
            continue
        asked[c.approach] = asked.get(c.approach, 0) + 1
        c = _with_reach(c, ctx)
        n_ok += c.refusal is None
        checked.append(c)
    return _rank(checked + refused)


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
    viewpoint: npt.ArrayLike | None = None,
) -> GraspCandidate:
    """Check and score any grasp pose (e.g. one the operator dragged) exactly as plan_grasps does.

    The width is recomputed from the object points between the pads at this pose.
    """
    ctx = _cached_context(object_points, scene_points, table_height, gripper, reachability, config, object_id,
                          viewpoint)
    return _evaluate(pose, ctx)
