"""Dataclasses that cross manipulation's border: grasp candidates and the pick/place plan.

The plan follows moveit_msgs/Grasp in spirit: a grasp pose, a pre-grasp approach, a post-grasp
retreat, then a place pose and a post-place retreat, with the gripper widths for each step.
Poses are 4x4 world-frame matrices in the gripper frame described in ``core.geometry``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

Approach = Literal["top", "side"]
"""How the gripper comes to the object: from above, or from the side (roughly horizontal)."""
PickPhase = Literal["approach", "grasp", "lift", "carry", "place", "retreat"]
"""The phases of one pick, in order; the executor reports each as it starts."""
PICK_PHASES: tuple[PickPhase, ...] = get_args(PickPhase)


@dataclass
class GraspCandidate:
    """One way to hold an object.

    pose: 4x4 gripper pose at the grasp (fingertip centre), world frame. width: finger opening at
    contact, metres. approach: 'top' or 'side'. score: total in [0, 1]; score_parts: its named parts
    (each in [0, 1]) so an operator can see why a grasp ranks where it does. refusal: why this grasp
    must not be executed, or None when it may.
    """

    pose: npt.NDArray[np.float64]
    width: float
    approach: Approach
    score: float
    score_parts: dict[str, float] = field(default_factory=dict)
    refusal: str | None = None
    object_id: int | None = None

    @property
    def valid(self) -> bool:
        return self.refusal is None

    @property
    def position(self) -> npt.NDArray[np.float64]:
        return self.pose[:3, 3]

    @property
    def approach_direction(self) -> npt.NDArray[np.float64]:
        return self.pose[:3, 2]

    def summary(self) -> str:
        parts = " ".join(f"{k}={v:.2f}" for k, v in self.score_parts.items())
        state = "ok" if self.valid else f"refused: {self.refusal}"
        return f"{self.approach} w={self.width * 100:.1f}cm score={self.score:.2f} [{parts}] {state}"


@dataclass
class PickPlan:
    """A pick-and-place plan for the executor.

    pre_grasp_distance: how far back along the approach direction the gripper starts.
    lift_height: how high above the grasp the object is lifted (world +Z).
    place_position: where the gripper centre goes over the tray before release (world).
    post_place_retreat: how far up the gripper retreats after release.
    """

    grasp: GraspCandidate
    pre_grasp_distance: float = 0.10
    lift_height: float = 0.20
    place_position: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    place_yaw: float = 0.0
    post_place_retreat: float = 0.15
    open_width: float = 0.08
    close_force_n: float = 40.0

    @property
    def pre_grasp_pose(self) -> npt.NDArray[np.float64]:
        pose = self.grasp.pose.copy()
        pose[:3, 3] -= self.grasp.approach_direction * self.pre_grasp_distance
        return pose

    @property
    def lift_pose(self) -> npt.NDArray[np.float64]:
        pose = self.grasp.pose.copy()
        pose[:3, 3] += np.array([0.0, 0.0, self.lift_height])
        return pose


SAME_GRASP_M = 0.01
SAME_GRASP_DEG = 15.0


def same_grasp(a: npt.ArrayLike, b: npt.ArrayLike) -> bool:
    """Is grasp pose ``a`` a repeat of ``b`` (4x4 world poses): within SAME_GRASP_M and SAME_GRASP_DEG,
    either way round about the approach axis (a parallel gripper turned 180 degrees holds the same
    way)? Used wherever a grasp that failed must not be tried again: the console's declutter and the
    clutter benchmark."""
    pa, pb = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if float(np.linalg.norm(pa[:3, 3] - pb[:3, 3])) > SAME_GRASP_M:
        return False
    flip = np.diag([-1.0, -1.0, 1.0])

    def degrees(r_a: npt.NDArray[np.float64], r_b: npt.NDArray[np.float64]) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(r_a.T @ r_b) - 1.0) / 2.0, -1.0, 1.0))))

    return min(degrees(pa[:3, :3], pb[:3, :3]), degrees(pa[:3, :3] @ flip, pb[:3, :3])) <= SAME_GRASP_DEG
