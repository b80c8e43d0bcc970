"""Score parts of a grasp candidate (each in [0, 1]), their weighted total, and the ranking.

What each part measures is in the package docstring; the checks in
:mod:`manipulation.grasps.checks` take the measurements these functions turn into scores.
"""

from __future__ import annotations

import numpy as np

from core.geometry import clamp, cross3
from core.grasp import Approach, GraspCandidate
from manipulation.grasps.config import FloatArray, GraspPlannerConfig
from manipulation.gripper import PandaGripper

ANTIPODAL_COS_ZERO = 0.5
"""A contact normal this far off the closing axis (cos; 60 degrees) scores 0."""
UNSEEN_FACE_COS = 0.3
"""A jaw whose contact normals all stay below this alignment faces a side the camera did not see."""


def antipodal(pads: FloatArray, closing_components: FloatArray, cfg: GraspPlannerConfig) -> float:
    """Alignment of the contact normals with the closing axis, averaged over the jaws that were
    seen; 0.5 when neither was. ``pads``: the points between the pads in the gripper frame;
    ``closing_components``: their unit normals' components along the closing axis (gripper Y)."""
    if len(pads) == 0:
        return 0.0
    y = pads[:, 1]
    alignment = np.abs(closing_components)
    jaws = []
    for zone in (y <= y.min() + cfg.contact_zone, y >= y.max() - cfg.contact_zone):
        align = alignment[zone]
        if len(align) == 0 or align.max() < UNSEEN_FACE_COS:
            continue  # that face was not observed
        jaws.append(float(np.clip((align - ANTIPODAL_COS_ZERO) / (1.0 - ANTIPODAL_COS_ZERO), 0.0, 1.0).mean()))
    if not jaws:
        return 0.5
    return float(np.mean(jaws))


def width_fit(needed: float, gripper: PandaGripper, cfg: GraspPlannerConfig) -> float:
    """1 with ``comfortable_gap`` to spare at the needed opening, falling linearly to 0 at ``min_finger_gap``."""
    span = max(cfg.comfortable_gap - cfg.min_finger_gap, 1e-9)
    return clamp((gripper.max_width - needed - cfg.min_finger_gap) / span, 0.0, 1.0)


def contact_depth(pads: FloatArray, gripper: PandaGripper, cfg: GraspPlannerConfig) -> float:
    """How much of the pad length the object covers, relative to ``contact_fraction``."""
    if not len(pads):
        return 0.0
    covered = float(np.ptp(pads[:, 2]))
    return clamp(covered / (cfg.contact_fraction * gripper.finger_depth), 0.0, 1.0)


def clearance(nearest: float, cfg: GraspPlannerConfig) -> float:
    """Distance from the nearest non-target scene point to the hand, over ``clearance_distance``."""
    return clamp(nearest / cfg.clearance_distance, 0.0, 1.0)


def approach(pose: FloatArray, cfg: GraspPlannerConfig) -> float:
    """1 straight down, ``side_approach_score`` horizontal, lower from below."""
    down = float(-pose[2, 2])
    s = cfg.side_approach_score
    return clamp(s + (1.0 - s) * down if down >= 0 else s * (1.0 + down), 0.0, 1.0)


def balance(centroid: FloatArray, pose: FloatArray, cfg: GraspPlannerConfig) -> float:
    """How close the object's centroid is to the closing line (gravity's lever arm about it)."""
    lever = float(abs(cross3(centroid - pose[:3, 3], [0.0, 0.0, -1.0]) @ pose[:3, 1]))
    return clamp(1.0 - lever / cfg.balance_distance, 0.0, 1.0) if cfg.balance_distance > 0 else 1.0


def approach_label(pose: FloatArray, cfg: GraspPlannerConfig) -> Approach:
    """'top' when the approach is within ``top_label_cos`` of straight down, else 'side'."""
    return "top" if -pose[2, 2] >= cfg.top_label_cos else "side"


def total(parts: dict[str, float], cfg: GraspPlannerConfig) -> float:
    """The weighted mean of the parts (``GraspPlannerConfig.weights``)."""
    total_w = sum(cfg.weights.get(k, 0.0) for k in parts)
    return float(sum(cfg.weights.get(k, 0.0) * v for k, v in parts.items()) / total_w) if total_w > 0 else 0.0


def rank(candidates: list[GraspCandidate]) -> list[GraspCandidate]:
    """Valid first, then refused; best score first within each."""
    return sorted(candidates, key=lambda c: (c.refusal is not None, -c.score))
