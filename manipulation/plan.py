"""From a chosen grasp to a pick/place plan for the executor."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from core.grasp import GraspCandidate, PickPlan
from manipulation.gripper import PandaGripper

DEFAULT_MIN_SCORE = 0.3
"""A valid grasp that scores below this is refused a plan unless the operator overrides the low score."""


class PlanError(ValueError):
    """The grasp may not be turned into a plan; the message says why, in operator's words."""


def make_pick_plan(
    grasp: GraspCandidate,
    place_position: npt.ArrayLike,
    *,
    pre_grasp_distance: float = 0.10,
    lift_height: float = 0.20,
    place_yaw: float = 0.0,
    post_place_retreat: float = 0.15,
    open_width: float | None = None,
    min_score: float = DEFAULT_MIN_SCORE,
    override_refusal: bool = False,
    gripper: PandaGripper | None = None,
) -> PickPlan:
    """Build the PickPlan for ``grasp``, or raise :class:`PlanError`.

    A refused grasp (width, collision, workspace, reach) never becomes a plan. A grasp that is valid
    but scores below ``min_score`` is refused too, unless ``override_refusal=True`` (the operator
    accepts a low-score grasp; this never overrides a refusal).
    ``open_width`` (approach and release opening) defaults to the gripper's ``max_width``: the opening
    the planner's collision check assumes by default (``GraspPlannerConfig.approach_opening``). Opening
    only to ``grasp.width`` (5 mm either side) made the sim's cube stick to a finger on release.
    """
    gripper = gripper or PandaGripper()
    if grasp.refusal is not None:
        note = " (override applies to a low score only, never to a refusal)" if override_refusal else ""
        raise PlanError(f"grasp refused: {grasp.refusal}{note}")
    if grasp.score < min_score and not override_refusal:
        raise PlanError(
            f"grasp score {grasp.score:.2f} is below {min_score:.2f}; choose another grasp or override the low score"
        )
    pose = np.asarray(grasp.pose, dtype=np.float64)
    if pose.shape != (4, 4) or not np.isfinite(pose).all():
        raise PlanError("grasp pose must be a finite 4x4 matrix")
    place = np.asarray(place_position, dtype=np.float64).reshape(-1)
    if place.shape != (3,) or not np.isfinite(place).all():
        raise PlanError(f"place position must be 3 finite numbers, got {np.asarray(place_position).tolist()}")
    for name, value in (
        ("pre_grasp_distance", pre_grasp_distance),
        ("lift_height", lift_height),
        ("post_place_retreat", post_place_retreat),
    ):
        if not np.isfinite(value) or value <= 0:
            raise PlanError(f"{name} must be a positive distance, got {value}")
    width = gripper.max_width if open_width is None else float(open_width)
    if not 0.0 < width <= gripper.max_width + 1e-9:
        raise PlanError(f"open width {width * 100:.1f} cm is outside the gripper's 0..{gripper.max_width * 100:.1f} cm")
    return PickPlan(
        grasp=grasp,
        pre_grasp_distance=float(pre_grasp_distance),
        lift_height=float(lift_height),
        place_position=place,
        place_yaw=float(place_yaw),
        post_place_retreat=float(post_place_retreat),
        open_width=float(width),
    )
