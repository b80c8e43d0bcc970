"""The grasp planner's settings, its score parts and the reachability callback's type."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

Reachability = Callable[[FloatArray], tuple[bool, str]]
"""``pose (4x4 world) -> (ok, reason when not)``: can the arm reach the grasp? Must not move the arm."""

ScorePart = Literal["antipodal", "width_fit", "contact_depth", "clearance", "approach", "balance", "reach"]
"""The named parts of a candidate's score (see the package docstring), in display order."""
SCORE_PARTS: tuple[ScorePart, ...] = get_args(ScorePart)

SideClosing = Literal["horizontal", "vertical"]
"""How a side grasp's fingers close: across the approach in the horizontal plane, or top and bottom."""


@dataclass
class GraspPlannerConfig:
    """Knobs of :class:`~manipulation.grasps.GraspPlanner` (metres, radians)."""

    n_antipodal: int = 16
    antipodal_side: bool = True
    n_top_yaws: int = 8
    n_side_directions: int = 4
    side_closings: tuple[SideClosing, ...] = ("horizontal", "vertical")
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


