"""Motion planning for any arm from its URDF: kinematics (Pinocchio), collision checks (coal),
free motions (OMPL), straight lines by IK, and timing within the limits (TOPP-RA).

Typical use, as the pick pipeline does it::

    robot = RobotModel(cell.describe_arm())
    scene = CollisionScene(robot, cell.fixtures(), scene_points, target_points, table_height=...)
    motion = PickMotionPlanner(robot, scene).plan(plan, cell.joint_positions()[:7])
"""

from core.trajectory import DEFAULT_SPEED_SCALE
from manipulation.motion.pick import ArmReach, MotionConfig, PickMotionError, PickMotionPlanner
from manipulation.motion.planner import MotionPlanner, MotionPlanningError, line_poses
from manipulation.motion.robot import IKSolution, RobotModel
from manipulation.motion.scene import CheckMode, Collision, CollisionScene
from manipulation.motion.timing import TimingError, time_path

__all__ = [
    "DEFAULT_SPEED_SCALE",
    "ArmReach",
    "CheckMode",
    "Collision",
    "CollisionScene",
    "IKSolution",
    "MotionConfig",
    "MotionPlanner",
    "MotionPlanningError",
    "PickMotionError",
    "PickMotionPlanner",
    "RobotModel",
    "TimingError",
    "line_poses",
    "time_path",
]
