"""Simulated world for the pick console: seeded pybullet scenes, an RGB-D camera, a Franka Panda
and a pick executor judged from physics. ``SimWorld`` is the entry point."""

from core.cell import ExecutionStep, PickOutcome
from sim.camera import CameraConfig
from sim.catalog import CATALOG, CATEGORIES, COLORS, CatalogEntry, find_entries, get_entry
from sim.robot import IKResult
from sim.scene import SceneObject, SceneSpec, TrayRegion, panda_urdf_path
from sim.world import SimWorld

__all__ = [
    "CATALOG",
    "CATEGORIES",
    "COLORS",
    "CameraConfig",
    "CatalogEntry",
    "ExecutionStep",
    "IKResult",
    "PickOutcome",
    "SceneObject",
    "SceneSpec",
    "SimWorld",
    "TrayRegion",
    "find_entries",
    "get_entry",
    "panda_urdf_path",
]
