"""Grasp candidates and pick/place plans from object clouds. Never imports pybullet or viser."""

from core.grasp import PICK_PHASES, GraspCandidate, PickPlan
from manipulation.grasps import SCORE_PARTS, GraspPlanner, GraspPlannerConfig, Reachability, plan_grasps, rescore
from manipulation.gripper import BOX_NAMES, PandaGripper, box_corners
from manipulation.plan import DEFAULT_MIN_SCORE, PlanError, make_pick_plan

__all__ = [
    "BOX_NAMES",
    "DEFAULT_MIN_SCORE",
    "PICK_PHASES",
    "SCORE_PARTS",
    "GraspCandidate",
    "GraspPlanner",
    "GraspPlannerConfig",
    "PandaGripper",
    "PickPlan",
    "PlanError",
    "Reachability",
    "box_corners",
    "make_pick_plan",
    "plan_grasps",
    "rescore",
]
