"""Ground-truth oracle grasps (ravens-style): a top-down grasp built from the sim's own state.

For tests, benchmarks and as a reference against which learned grasps are measured. It reads the
object's true pose and catalog size, so it is not available to a real robot.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.geometry import quat_xyzw_to_matrix
from core.grasp import GraspCandidate, PickPlan
from sim.world import SimWorld

FloatArray = npt.NDArray[np.float64]


def top_down_rotation(closing_axis_xy: npt.ArrayLike) -> FloatArray:
    """Gripper rotation with z = (0, 0, -1) (approach down) and y along ``closing_axis_xy``."""
    a = np.asarray(closing_axis_xy, dtype=np.float64)[:2]
    y = np.array([a[0], a[1], 0.0]) / np.linalg.norm(a)
    z = np.array([0.0, 0.0, -1.0])
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def oracle_top_down_grasp(world: SimWorld, object_id: int, depth_below_top_m: float = 0.025,
                          height_offset_m: float = 0.0) -> GraspCandidate:
    """Top-down grasp of object ``object_id``: fingers close across its narrowest horizontal
    axis, the grasp point on the AABB centre line, ``depth_below_top_m`` below the top (never
    below mid-height). ``height_offset_m`` shifts it up (tests use it to grasp air)."""
    obj = world.objects[object_id]
    e = obj.entry
    lo, hi = world.object_aabb(object_id)
    centre = (lo + hi) / 2.0
    # The object's own x/y axes after its base orientation: dims_m is measured along them.
    rot = world.object_pose(object_id)[:3, :3]
    local = rot @ quat_xyzw_to_matrix(e.base_orientation_xyzw).T
    axis = local[:, 0] if e.dims_m[0] <= e.dims_m[1] else local[:, 1]
    if np.linalg.norm(axis[:2]) < 1e-6:  # toppled object: fall back to world x
        axis = np.array([1.0, 0.0, 0.0])
    pose = np.eye(4)
    pose[:3, :3] = top_down_rotation(axis[:2])
    z = max(hi[2] - depth_below_top_m, lo[2] + 0.5 * (hi[2] - lo[2]))
    pose[:3, 3] = [centre[0], centre[1], z + height_offset_m]
    return GraspCandidate(pose=pose, width=float(e.min_width_m), approach="top", score=1.0, object_id=object_id)


def oracle_plan(world: SimWorld, object_id: int, slot: int | None = None, height_offset_m: float = 0.0) -> PickPlan:
    """A pick/place plan from the oracle grasp into a free tray slot."""
    return PickPlan(
        grasp=oracle_top_down_grasp(world, object_id, height_offset_m=height_offset_m),
        place_position=world.place_position(slot),
    )
