"""Grasp candidates and pick/place plans from object clouds. Never imports pybullet or viser."""

from manipulation.grasps import SCORE_PARTS, GraspPlannerConfig, plan_grasps, rescore
from manipulation.gripper import BOX_NAMES, PandaGripper, box_corners
from manipulation.plan import PlanError, make_pick_plan
from core.grasp import PICK_PHASES, GraspCandidate, PickPlan

__all__ = [
    "BOX_NAMES",
    "PICK_PHASES",
    "SCORE_PARTS",
    "GraspCandidate",
    "GraspPlannerConfig",
    "PandaGripper",
    "PickPlan",
    "PlanError",
    "box_corners",
    "make_pick_plan",
    "plan_grasps",
    "rescore",
]
