"""The work cell: the one seam between the pick pipeline and whatever holds the camera and the arm.

A cell is three faces: a :class:`Camera` (RGB-D frames with intrinsics and the camera's pose), a
:class:`CellLayout` (the fixed parts: the table, the tray, the regions queries can name) and an arm
that picks (:class:`PickingArm`, over the joint-trajectory interface of ``core.arm``). A detector needs
a camera and a layout only; :class:`WorkCell` is all three. ``sim.SimWorld`` implements it over
pybullet; a ROS 2 bridge or real hardware implements the same methods. The console, the benchmarks and
the pipeline talk to a cell only through these interfaces, so what they measure is what the operator runs.

Everything that crosses this border is a small dataclass of numpy arrays in the world frame (+Z up,
metres): frames (:class:`core.frames.RGBDFrame`), boxes, plans (:class:`core.grasp.PickPlan`) and
outcomes (:class:`PickOutcome`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Protocol, get_args, runtime_checkable

import numpy as np
import numpy.typing as npt

from core.arm import ArmDescription
from core.frames import RGBDFrame
from core.grasp import PickPhase, PickPlan
from core.trajectory import MotionSegment, PickMotion

FloatArray = npt.NDArray[np.float64]

Point3 = tuple[float, float, float]
Box = tuple[Point3, Point3]
"""An axis-aligned world-frame box as its (lo, hi) corners."""

FailureKind = Literal[
    "no_ik",
    "collision_on_approach",
    "nothing_grasped",
    "slipped_on_lift",
    "dropped_in_carry",
    "missed_tray",
    "stopped",
    "no_motion",
    "refused_by_check",
    "arm_fault",
]
"""Why a pick failed, in pick order: no IK for some phase pose; the arm touched another object, the
table or the tray on its way to the pre-grasp pose (or the hand knocked the target before closing);
the fingers closed on nothing, or on something other than the target; the object
slipped out on the lift, was dropped during the carry, or did not end up in the tray; the operator
stopped the run; no collision-free motion was found; the check before motion (the twin) refused the
planned motion (these two happen before the arm moves); the arm's controller gave up on a motion
midway or stopped answering (a tolerance broken, a timeout, the arm gone)."""
FAILURE_KINDS: tuple[FailureKind, ...] = get_args(FailureKind)


@dataclass
class ExecutionStep:
    """A snapshot sent to ``on_step`` at a steady sim-time period while the arm moves."""

    phase: PickPhase
    sim_time_s: float
    joint_names: list[str]
    joint_positions: FloatArray
    gripper_width: float


@dataclass
class PickOutcome:
    """What happened, decided from physics (or the hardware's sensors), never from the plan.

    grasped: lifted with the hand (touching a finger, near the gripper) after the lift. held_after_carry: still touching
    a finger and near the gripper after the carry. in_tray: resting inside the tray's footprint,
    below its rim. failed_phase: the first phase that failed (None on success).
    """

    success: bool
    grasped: bool
    held_after_carry: bool
    in_tray: bool
    failed_phase: PickPhase | None
    reason: str
    phases_completed: list[PickPhase] = field(default_factory=list)
    sim_seconds: float = 0.0
    object_final_position: FloatArray = field(default_factory=lambda: np.zeros(3))
    failure: FailureKind | None = None
    picked_object: int | None = None
    """The cell's id of the object the pick was judged on: the target's, or (``PickTarget.any_object``)
    the object the fingers closed on instead. None when the cell cannot tell."""
    target_label: str = ""
    """What the cell knows the target was (the sim's ground-truth name), for the episode log."""

    def to_dict(self) -> dict[str, object]:
        """The outcome as plain JSON values: what recordings, reports and replays store."""
        return {
            "success": bool(self.success),
            "grasped": bool(self.grasped),
            "held_after_carry": bool(self.held_after_carry),
            "in_tray": bool(self.in_tray),
            "failed_phase": self.failed_phase,
            "failure": self.failure,
            "reason": self.reason,
            "phases_completed": list(self.phases_completed),
            "sim_seconds": float(self.sim_seconds),
            "object_final_position": [float(v) for v in np.asarray(self.object_final_position).reshape(-1)],
        }

    def describe(self) -> str:
        """The outcome in one sentence for the operator."""
        if self.success:
            return f"Pick succeeded: object lifted, carried and placed in the tray ({self.sim_seconds:.1f} s sim)."
        return f"Pick failed during {self.failed_phase or 'unknown phase'}: {self.reason}"


@dataclass(frozen=True)
class PickTarget:
    """The object a plan is for, as the camera saw it: its mask in ``frame``.

    A cell that can judge the outcome from ground truth (the sim) maps the mask to its own object;
    hardware judges from its sensors and may ignore it.
    """

    frame: RGBDFrame
    mask: npt.NDArray[np.bool_]
    label: str = ""
    any_object: bool = False
    """Clutter removal's rule: the pick succeeds with whichever object the fingers close on, not only
    the one under the mask (a segment of a pile can cover parts of two). Off for an operator's pick:
    the object asked for is the one that counts."""


class TargetError(ValueError):
    """The cell cannot tell which object a :class:`PickTarget` means (e.g. the mask covers only table)."""


FixtureKind = Literal["table", "tray"]


@dataclass(frozen=True)
class Fixture:
    """A solid fixed part of the cell as a world box: what motion must keep clear of and the 3D view
    draws. name: unique ("table", "tray/floor", "tray/wall+x")."""

    name: str
    kind: FixtureKind
    lo: Point3
    hi: Point3

    @property
    def center(self) -> FloatArray:
        return (np.asarray(self.lo, dtype=np.float64) + np.asarray(self.hi, dtype=np.float64)) / 2.0

    @property
    def size(self) -> FloatArray:
        return np.asarray(self.hi, dtype=np.float64) - np.asarray(self.lo, dtype=np.float64)


StepCallback = Callable[[ExecutionStep], None]
LiftPlanner = Callable[[FloatArray, float, float], MotionSegment | None]
"""(joints now, lift height, gripper opening) -> a timed straight line up from there, or None: what
a cell asks when a guarded approach stopped short of the grasp and the planned lift no longer starts
where the arm is."""
PhaseCallback = Callable[[PickPhase], None]


@runtime_checkable
class PreviewCamera(Protocol):
    """A cell whose camera can also give a cheaper picture for watching (the live view during a pick).

    Optional beside :class:`WorkCell`: a cell without it is watched through ``capture``.
    """

    def capture_preview(self, scale: float) -> RGBDFrame:
        """A frame of the camera's view at ``scale`` times its resolution (0 < scale <= 1), for
        display only: true colour, intrinsics scaled to match, depth without sensor noise."""
        ...


@dataclass(frozen=True)
class CellStatus:
    """Whether a cell answers now, and what is missing when it does not (in words, for the operator)."""

    ok: bool
    reason: str = ""


class CellUnavailable(RuntimeError):
    """A cell in another process (:class:`ReportsHealth`) does not answer now: its camera or its arm
    is gone. The message says what is missing, for the operator; the session says it and goes on."""


@runtime_checkable
class ReportsHealth(Protocol):
    """A cell in another process (a ROS 2 graph, hardware) that can vanish and come back.

    Optional beside :class:`WorkCell`: a cell without it (the in-process sim) is always there.
    """

    def status(self) -> CellStatus:
        """Whether the cell's camera and arm answer now (cheap: called about once a second)."""
        ...


@runtime_checkable
class BoundedWorkspace(Protocol):
    """A cell whose gripper must stay inside a box (a real arm's safety limit).

    Optional beside :class:`WorkCell`: the pipeline's motion check refuses a motion that leaves it,
    so the operator sees why before anything moves.
    """

    def workspace_violation(self, motion: PickMotion) -> str | None:
        """The first waypoint of ``motion`` whose gripper leaves the workspace, in words; None when none does."""
        ...


@runtime_checkable
class Camera(Protocol):
    """A camera: RGB-D frames with intrinsics and the camera's pose in the world."""

    def capture(self) -> RGBDFrame:
        """A fresh RGB-D frame with intrinsics and the camera pose."""
        ...


@runtime_checkable
class CellLayout(Protocol):
    """The fixed parts of a cell, as perception and motion need them."""

    @property
    def table_height(self) -> float:
        """World z of the table top (m); NaN when unknown (perception then finds the plane itself)."""
        ...

    def fixtures(self) -> tuple[Fixture, ...]:
        """The table and the tray as solid boxes (empty when unknown)."""
        ...

    def fixture_boxes(self) -> tuple[Box, ...]:
        """Boxes of what the camera sees besides the objects (robot links at their current joints,
        tray walls and floor): perception masks them out."""
        ...

    def named_regions(self) -> dict[str, Box]:
        """World boxes that queries can name ("in the tray")."""
        ...


@runtime_checkable
class PickingArm(Protocol):
    """The arm face of a work cell: runs a checked :class:`core.trajectory.PickMotion` and judges it."""

    def describe_arm(self) -> ArmDescription: ...

    def reachability_check(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        """Can the gripper reach this 4x4 world pose? (ok, reason when not). Must not move the arm."""
        ...

    def place_position(self) -> FloatArray:
        """Where the gripper centre goes to release the next object (world)."""
        ...

    def joint_names(self) -> list[str]: ...

    def joint_positions(self) -> FloatArray: ...

    def robot_description(self) -> Path:
        """The arm's URDF, for display."""
        ...

    def execute(
        self,
        plan: PickPlan,
        target: PickTarget,
        motion: PickMotion,
        *,
        on_step: StepCallback | None = None,
        on_phase: PhaseCallback | None = None,
        stop: threading.Event | None = None,
        lift_from: LiftPlanner | None = None,
    ) -> PickOutcome:
        """Run ``motion`` (planned and checked for ``plan``); return the outcome once the arm is back
        or stopped. Setting ``stop`` halts the arm at the next control step. Raises
        :class:`TargetError` when the target is unknown."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class SensingCell(Camera, CellLayout, Protocol):
    """A camera and the layout it looks at: all that detection needs."""


@runtime_checkable
class WorkCell(Camera, CellLayout, PickingArm, Protocol):
    """A camera over a table, an arm that can pick from it, and the fixtures around them.

    Methods may be called from any thread; an implementation serialises them as it needs to.
    """
