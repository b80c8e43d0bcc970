"""The seed's rule-based grasp planner, reproduced as a baseline (``--planner heuristic``).

Source: ``shared/seeds/detection-manipulation-pipeline.txt``, ``GraspPlanner`` and
``ObjectPoseEstimator._classify_object_type``. What is kept exactly as the seed wrote it:

- object description: centroid = mean of the object's points, ``dimensions`` = axis-aligned extents
  of the points (the seed takes them in its camera frame with identity orientation; here in the world
  frame, z up, which is the frame its "z = height" rules assume);
- shape class from the aspect ratios ``dims / min(dims)``: ``tall`` if z > 3, ``flat`` if x > 2 and
  y > 2, ``cuboid`` if all < 2, else ``irregular``;
- the grasp rules per class (cylindrical: 8 radial side grasps at the radius, ``center z + height/2``,
  closing axis world z; planar: 4 top-down edge grasps, closing axis world x; box: 4 top-down corner
  grasps closing along world y, then 5 face grasps closing along world x; generic: one top-down grasp
  ``max(dims)/2`` above the centroid closing along y) with the seed's widths;
- ``_calculate_grasp_orientation``: z = approach, y = closing axis made orthogonal to it (world x
  when degenerate), x = y cross z — which is exactly this project's gripper frame, so no axis
  remapping is needed; the seed's grasp position is taken as the gripper origin (between the
  fingertips);
- quality: ``0.4 * min(1, mean(dims) / 0.1) + 0.4 * (0.8 for PALM / PINCH, 0.6 otherwise) + 0.2 * 0.9``,
  clamped to [0.1, 1]; grasps below ``min_grasp_quality = 0.3`` are dropped; the rest sorted by
  quality, highest first (a stable sort, so ties keep the generation order and the first rule wins).

The seed has no collision, width or reachability checks: every returned candidate has
``refusal=None``. Its score parts are the seed's three quality factors.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.grasp import GraspCandidate

FloatArray = npt.NDArray[np.float64]

MIN_GRASP_QUALITY = 0.3
HEURISTIC_SCORE_PARTS: tuple[str, ...] = ("size_factor", "stability_factor", "accessibility_factor")


def classify_object_type(dimensions: npt.ArrayLike) -> str:
    """The seed's ``_classify_object_type`` (dims x, y, z with z the height)."""
    dims = np.asarray(dimensions, dtype=np.float64)
    aspect = dims / max(float(np.min(dims)), 1e-9)
    if aspect[2] > 3:
        return "tall_object"
    if aspect[0] > 2 and aspect[1] > 2:
        return "flat_object"
    if np.all(aspect < 2):
        return "cuboid_object"
    return "irregular_object"


def seed_orientation(approach_dir: npt.ArrayLike, grasp_axis: npt.ArrayLike) -> FloatArray:
    """The seed's ``_calculate_grasp_orientation`` as a rotation matrix (columns x, y, z)."""
    approach = np.asarray(approach_dir, dtype=np.float64)
    approach = approach / np.linalg.norm(approach)
    axis = np.asarray(grasp_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    z = approach
    y = axis - np.dot(axis, z) * z
    y = y / np.linalg.norm(y) if np.linalg.norm(y) > 0.001 else np.array([1.0, 0.0, 0.0])
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def _quality(dimensions: FloatArray, grasp_type: str) -> tuple[float, dict[str, float]]:
    size_factor = min(1.0, float(np.mean(dimensions)) / 0.1)
    stability = 0.8 if grasp_type in ("palm", "pinch") else 0.6
    access = 0.9
    quality = size_factor * 0.4 + stability * 0.4 + access * 0.2
    parts = {"size_factor": size_factor, "stability_factor": stability, "accessibility_factor": access}
    return float(min(1.0, max(0.1, quality))), parts


def _candidate(position, approach, axis, width, grasp_type, dims, object_id) -> GraspCandidate:
    pose = np.eye(4)
    pose[:3, :3] = seed_orientation(approach, axis)
    pose[:3, 3] = position
    score, parts = _quality(dims, grasp_type)
    label = "top" if np.asarray(approach, float)[2] < -0.7 else "side"
    return GraspCandidate(pose=pose, width=float(width), approach=label, score=score, score_parts=parts,
                          refusal=None, object_id=object_id)


def plan_heuristic_grasps(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None = None,
    table_height: float = 0.0,
    *,
    object_id: int | None = None,
    **_: object,
) -> list[GraspCandidate]:
    """The seed's grasps for one object cloud, best first (see the module docstring).

    ``scene_points`` and ``table_height`` are accepted for a common planner signature and ignored,
    as the seed ignores the scene.
    """
    pts = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        raise ValueError("object_points is empty: there is nothing to grasp")
    center = pts.mean(axis=0)
    dims = pts.max(axis=0) - pts.min(axis=0)
    kind = classify_object_type(dims)
    out: list[GraspCandidate] = []
    down = np.array([0.0, 0.0, -1.0])
    if kind == "tall_object":
        radius = max(dims[0], dims[1]) / 2
        height = dims[2]
        for i in range(8):
            angle = 2 * np.pi * i / 8
            off = np.array([radius * np.cos(angle), radius * np.sin(angle)])
            pos = np.array([center[0] + off[0], center[1] + off[1], center[2] + height / 2])
            approach = -np.array([off[0], off[1], 0.0])
            approach /= np.linalg.norm(approach)
            out.append(_candidate(pos, approach, [0, 0, 1], min(0.08, radius * 1.5), "pinch", dims, object_id))
    elif kind == "flat_object":
        thickness = float(np.min(dims))
        width = float(np.max(dims))
        length = float(np.sort(dims)[1])
        for off in ([width / 2, 0, thickness / 2], [-width / 2, 0, thickness / 2],
                    [0, length / 2, thickness / 2], [0, -length / 2, thickness / 2]):
            out.append(_candidate(center + np.array(off), down, [1, 0, 0], min(0.06, length * 0.7), "lateral",
                                  dims, object_id))
    elif kind == "cuboid_object":
        for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            off = np.array([sx * dims[0] / 2, sy * dims[1] / 2, 0.0])
            out.append(_candidate(center + off, down, [0, 1, 0], min(0.08, max(dims[0], dims[1]) * 0.8), "palm",
                                  dims, object_id))
        for off in ([0, 0, dims[2] / 2], [dims[0] / 2, 0, 0], [-dims[0] / 2, 0, 0], [0, dims[1] / 2, 0],
                    [0, -dims[1] / 2, 0]):
            off = np.asarray(off, dtype=np.float64)
            if abs(off[2]) > 0:
                approach = down
            elif abs(off[0]) > 0:
                approach = np.array([-np.sign(off[0]), 0.0, 0.0])
            else:
                approach = np.array([0.0, -np.sign(off[1]), 0.0])
            out.append(_candidate(center + off, approach, [1, 0, 0], min(0.08, max(dims[0], dims[1]) * 0.6), "palm",
                                  dims, object_id))
    else:
        pos = center + np.array([0.0, 0.0, float(np.max(dims)) / 2])
        out.append(_candidate(pos, down, [0, 1, 0], min(0.1, float(np.mean(dims)) * 2), "palm", dims, object_id))
    kept = [g for g in out if g.score >= MIN_GRASP_QUALITY]
    kept.sort(key=lambda g: g.score, reverse=True)
    return kept
