"""The arm's side of a work cell: joint states, its URDF, joint trajectories, the gripper, stop.

What a ros2_control arm exposes (``/joint_states``, FollowJointTrajectory, GripperCommand) and what
the sim's Panda implements the same way, so that the motion the pipeline plans and checks is the
motion every arm runs. An arm knows nothing of cameras, objects or picks.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from core.trajectory import JointTrajectory

FloatArray = npt.NDArray[np.float64]

TrajectoryStatus = Literal["succeeded", "contact", "stopped", "rejected", "aborted"]
"""How a trajectory ended: ran to its end; a guarded segment met contact and the arm holds there;
the stop request halted it; the arm refused it before moving; the controller gave up on it midway
or never answered (a tolerance broken, a timeout, the arm gone). The reason says why."""


@dataclass(frozen=True)
class ArmDescription:
    """What motion planning needs to know of an arm, beyond its URDF's joints and limits.

    joint_names: the planning group, the joints a trajectory names, in order. gripper_frame: the
    URDF frame of the gripper's grasp point (``core.geometry``'s gripper frame). base_pose: the
    URDF root's 4x4 pose in the world. max_acceleration: per joint (rad/s^2): a URDF has none, the
    maker's specification does. home: where the arm rests between picks. gripper_max_opening_m:
    the widest the fingers open.
    """

    urdf: Path
    joint_names: tuple[str, ...]
    gripper_frame: str
    base_pose: FloatArray
    max_acceleration: tuple[float, ...]
    home: tuple[float, ...]
    gripper_max_opening_m: float


@dataclass(frozen=True)
class TrajectoryResult:
    """What became of one trajectory: status, the joints where the arm ended, and why in words."""

    status: TrajectoryStatus
    positions: FloatArray
    reason: str = ""
    time_s: float = 0.0
    """How far into the trajectory the arm got (s)."""


@dataclass(frozen=True)
class GripperResult:
    """GripperCommand's result: the opening reached (m), and whether the fingers stalled on something
    before reaching the goal."""

    position_m: float
    stalled: bool
    reached_goal: bool


@runtime_checkable
class Arm(Protocol):
    """An arm that runs joint trajectories. Methods may be called from any thread."""

    def describe_arm(self) -> ArmDescription: ...

    def joint_names(self) -> list[str]:
        """Every joint the arm reports, the planning group's first."""
        ...

    def joint_positions(self) -> FloatArray: ...

    def robot_description(self) -> Path:
        """The arm's URDF."""
        ...

    def follow_trajectory(
        self, trajectory: JointTrajectory, *, guarded: bool = False, stop: threading.Event | None = None
    ) -> TrajectoryResult:
        """Run ``trajectory`` from its first sample (which must be where the arm is) to its end.
        guarded: stop at the first contact the arm senses and hold there (status ``contact``)."""
        ...

    def command_gripper(self, width_m: float, max_effort_n: float, *, stop: threading.Event | None = None) -> GripperResult:
        """Open or close the fingers to ``width_m`` with at most ``max_effort_n``; returns when they
        reach it or stall."""
        ...

    def stop_motion(self) -> None:
        """Halt where the arm is now and hold."""
        ...


def joint_limits_violation(
    trajectory: JointTrajectory, lower: npt.ArrayLike, upper: npt.ArrayLike, tolerance: float = 1e-6
) -> str | None:
    """The first sample of ``trajectory`` outside [lower, upper], in words; None when inside."""
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    below = trajectory.positions < lo - tolerance
    above = trajectory.positions > hi + tolerance
    bad = np.argwhere(below | above)
    if bad.size == 0:
        return None
    i, j = (int(v) for v in bad[0])
    value = float(trajectory.positions[i, j])
    return (
        f"{trajectory.joint_names[j]} would go to {value:.3f} rad at {trajectory.times_s[i]:.2f} s, "
        f"outside its limits [{lo[j]:.3f}, {hi[j]:.3f}]"
    )
