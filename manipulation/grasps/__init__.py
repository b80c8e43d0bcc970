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

Every candidate, generated or operator-adjusted (:meth:`GraspPlanner.rescore`), is checked by one
function (``checks.evaluate``):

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

:class:`GraspPlanner` holds the settings, the gripper model and a small cache of planning contexts
(voxelised cloud, normals, cropped scene) keyed on the input arrays' contents, so
:meth:`GraspPlanner.rescore` of a pose the operator drags costs one evaluation plus one reachability
call. The cache belongs to the planner: two planners share nothing, and :func:`plan_grasps` /
:func:`rescore` (one-off calls on a planner of their own) keep nothing.

Modules: ``config`` (settings, score parts), ``context`` (the per-target geometry), ``candidates``
(pose generation), ``checks`` (width, collision, workspace, reach), ``scoring`` (the parts and their
total), ``planner`` (:class:`GraspPlanner`).
"""

from manipulation.grasps.config import SCORE_PARTS, GraspPlannerConfig, Reachability, ScorePart, SideClosing
from manipulation.grasps.context import PlanningContext, estimate_normals
from manipulation.grasps.planner import GraspPlanner, plan_grasps, rescore

__all__ = [
    "SCORE_PARTS",
    "GraspPlanner",
    "GraspPlannerConfig",
    "PlanningContext",
    "Reachability",
    "ScorePart",
    "SideClosing",
    "estimate_normals",
    "plan_grasps",
    "rescore",
]
