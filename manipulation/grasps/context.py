"""What every candidate of one target is generated and checked against: the planning context.

Built once per target (voxelised cloud, normals, the scene cropped to what the hand can touch) and
reused for every candidate and every re-score; :class:`~manipulation.grasps.GraspPlanner` keeps the
last few in its own cache.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from manipulation.grasps.config import FloatArray, GraspPlannerConfig
from manipulation.gripper import PandaGripper


@dataclass
class PlanningContext:
    """One target's geometry as the checks see it, with the planner settings it was built for."""

    obj: FloatArray
    """The voxelised target cloud."""
    normals: FloatArray
    """Unit normals of ``obj``."""
    centroid: FloatArray
    scene: FloatArray
    """Non-target scene points near the target (table surface points removed)."""
    near_target: FloatArray
    """Scene points within ``target_exclusion_radius`` of the target: treated as the target."""
    table_height: float
    gripper: PandaGripper
    config: GraspPlannerConfig
    min_horizontal_extent: float
    narrow_angle: float
    """Direction (radians about +Z) of the object's smallest horizontal extent."""
    _radii: dict[tuple[float, float], float] = field(default_factory=dict, repr=False)
    _boxes: dict[tuple[float, float], tuple[FloatArray, FloatArray]] = field(default_factory=dict, repr=False)

    def hand_radius(self, opening: float, sweep: float) -> float:
        """Radius around the gripper origin that holds every hand box at ``opening`` with ``sweep``
        (memoised: every candidate asks with the same opening)."""
        key = (opening, sweep)
        radius = self._radii.get(key)
        if radius is None:
            radius = self._radii[key] = self.gripper.bounding_radius(opening, sweep)
        return radius

    def hand_boxes(self, opening: float, sweep: float) -> tuple[FloatArray, FloatArray]:
        """(centres, half extents), each (3, 3), of the hand's boxes in the gripper frame at
        ``opening`` with ``sweep``, in BOX_NAMES order (memoised like :meth:`hand_radius`)."""
        key = (opening, sweep)
        boxes = self._boxes.get(key)
        if boxes is None:
            local = self.gripper.local_boxes(opening, sweep)
            boxes = self._boxes[key] = (np.stack([c for c, _ in local]), np.stack([e for _, e in local]) / 2.0)
        return boxes


def as_points(points: npt.ArrayLike | None, name: str, *, finite: bool = True) -> FloatArray:
    """``points`` as an (N, 3) float64 array (None or empty: (0, 3)) of its finite points (all of
    them with ``finite=False``, for a caller whose own test drops the rest); raises on another shape."""
    if points is None:
        return np.zeros((0, 3))
    arr = np.asarray(points, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, 3))
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {arr.shape}")
    return arr[np.isfinite(arr).all(axis=1)] if finite else arr


def estimate_normals(
    points: FloatArray, config: GraspPlannerConfig, viewpoint: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """(voxelised points, unit normals) of a cloud, with open3d. Normals face ``viewpoint`` when
    given (the camera: every observed surface faces it), else away from the centroid."""
    import open3d as o3d  # lazy: a slow import that the console pays once, off the GUI thread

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


def make_context(
    object_points: npt.ArrayLike,
    scene_points: npt.ArrayLike | None,
    table_height: float,
    gripper: PandaGripper,
    config: GraspPlannerConfig,
    viewpoint: npt.ArrayLike | None,
) -> PlanningContext:
    """The planning context of one target; raises ValueError when ``object_points`` is empty."""
    raw = as_points(object_points, "object_points")
    if len(raw) == 0:
        raise ValueError("object_points is empty: there is nothing to grasp")
    obj, normals = estimate_normals(raw, config, viewpoint)
    centroid = obj.mean(axis=0)
    # Only the scene near the target can touch the hand: crop once, here. A point with a NaN or an
    # infinite coordinate fails the crop's distance test, so the crop is also the finite filter.
    scene = as_points(scene_points, "scene_points", finite=False)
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
            dist, _ = KDTree(raw).query(scene[in_box], k=1, distance_upper_bound=r)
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
    return PlanningContext(
        obj=obj,
        normals=normals,
        centroid=centroid,
        scene=scene,
        near_target=near_target,
        table_height=float(table_height),
        gripper=gripper,
        config=config,
        min_horizontal_extent=float(spans[narrow]),
        narrow_angle=float(angles[narrow]),
    )
