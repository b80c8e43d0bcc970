"""A pick executor for hardware, judged by the arm's and the camera's sensors, and a work cell made of parts.

``sim.executor`` judges a pick from the physics state (finger contacts, the object's pose); a real cell
has no such state, only what its sensors report. :func:`execute_sensed` runs a checked
:class:`core.trajectory.PickMotion` through the :class:`core.arm.Arm` face alone (``follow_trajectory``,
``command_gripper``, ``joint_positions``, ``stop_motion``) and judges each phase from the finger
joints and, at the end, from a second camera frame. :class:`ComposedCell` is a
:class:`core.cell.WorkCell` composed of a :class:`core.cell.Camera`, a :class:`core.cell.CellLayout`
and an :class:`core.arm.Arm` (a ROS 2 camera and arm; or the sim's world as all three, which is how
the tests and ``benchmarks.outcome`` measure these rules against physics).

Phases and ``on_phase`` calls are those of ``sim.executor``: approach (open the gripper, the free
motion, the guarded line in), grasp (close), lift, carry, place (down, open), retreat (up, home). The
rules, each with its reason (the thresholds are :class:`SensedConfig`'s):

- A motion whose first sample is not where the arm is fails ``no_motion`` before anything moves: a
  trajectory controller refuses such a goal, and the plan was made for another start. A trajectory
  the arm ``rejected`` later fails ``no_motion`` with the arm's reason. One its controller ``aborted``
  midway (a tolerance broken, a timeout, the arm gone) fails ``arm_fault``; the arm is told to hold
  and nothing more is commanded: its state is not known, so a recovery move would be a guess.
- ``stopped`` from the arm, or the stop event set, fails ``stopped`` and the arm is told to hold
  (``stop_motion``): the operator's stop wins over every judgement, and nothing is opened or moved after it.
- ``contact`` on a guarded segment (the line in) ends the move where the arm met something; the
  gripper closes there, as the sim's guarded approach does. The planned lift then no longer starts
  where the arm is: with ``lift_from`` the line up is planned from the arm's joints
  (``lift_from(q_now, plan.lift_height, opening)``). Once the object is up, a segment that does not
  start where the arm is (the carry after such a lift) is joined to it by a slow joint-space line of at
  most ``bridge_max_rad`` per joint; a wider gap fails ``no_motion`` (a joint line that long is no longer
  near the checked path). Before that (no lift planner, or none found) the gap fails ``no_motion``: the
  only way to the planned lift's start is down into whatever stopped the arm.
- ``contact`` on any other segment fails the phase it happened in: ``collision_on_approach`` before
  the grasp; ``slipped_on_lift``, ``dropped_in_carry`` or ``missed_tray`` (the sim's kinds for the lift,
  the carry and the place) with a reason that says the arm met contact, since whatever it hit, the
  hold can no longer be trusted. On the retreat the object has been released already: the arm holds
  there and the placement is judged from the camera as usual (the note says where it stopped).
- Grasped (judged after the lift): the close ended short of its goal (stalled, or out of time) at an
  opening of at least ``min_held_width_m`` (the fingers did not close fully: something is between
  them), and after the lift and a short hold the fingers, re-read from the arm's joints, are still
  at least ``kept_width_fraction`` of that width: the fingers keep squeezing, so a grasp that lost
  its object closes nearly fully, while a held object only settles a little deeper. A close that
  reaches the goal or ends narrower than ``min_held_width_m`` fails ``nothing_grasped`` at the grasp;
  fingers that closed further than that during the lift fail ``slipped_on_lift``.
- Held after the carry: after a short hold the fingers are still at least ``kept_width_fraction`` of
  the width they held after the lift (and at least ``min_held_width_m``), else ``dropped_in_carry``.
- Placed (after the retreat and a settle hold): a new frame from the camera is compared with
  ``target.frame``, the frame the target was seen in. The camera must be fixed: the comparison is per
  pixel. The two frames may differ by a global depth scale (the pipeline corrects the frames it
  observes against the table, a raw capture is not corrected, and a depth camera's scale drifts), so
  the ratio is measured first as the median ratio over every pixel valid in both (nearly all static)
  and divided out. Then: *gone* when at least ``gone_fraction`` of the target mask's valid pixels now
  see at least ``depth_change_m`` deeper (or see nothing): what was in front of the table there is no
  longer. *Arrived* when at least ``min_new_tray_points`` pixels now see a point inside the layout's
  tray region (the named region whose name contains "tray"), at least ``floor_clearance_m`` above the
  tray floor (the top of the tray fixture under the region's centre) and outside the fixture boxes
  (robot links, tray walls), and that point is at least ``depth_change_m`` nearer the camera than the
  pixel saw before: something new lies in the tray. Gone and arrived: placed (success). Gone and
  nothing new in the tray: ``missed_tray``. Still there and something new in the tray: the fingers
  held another object, ``nothing_grasped`` (the cell's kind for closing on something other than the
  target), unless ``target.any_object`` (clutter removal), where any object in the tray is a success.
  Still there and nothing new: ``missed_tray``, the reason saying it is still at its spot. A camera
  that does not see the tray, or a second look that fails, cannot confirm a placement: ``missed_tray``.
- On a failure after the arm moved (not after a stop), the gripper opens and, when the pipeline gave
  a ``lift_from`` planner, the hand backs off straight up by ``recovery_lift_m``, unguarded (up is
  away from what it touched). Then the arm stays there: this module has no free-motion planner to go
  home safely, and the next pick is planned from wherever the arm is. Recovery is best effort.

``sim_seconds`` is the arm's time: the sum of the trajectories' ``time_s`` (the arm's clock: sim time
in the sim, real time on hardware) plus the wall time the gripper commands took (real time on
hardware; in the sim only their compute time, so less than the sim's clock). ``picked_object`` is
None (sensors do not know object ids); ``target_label`` is the target's label; ``on_step`` gets a step
after every trajectory and gripper command, its ``sim_time_s`` the pick's arm time so far (from 0);
``object_final_position`` is the centroid of the new points in the tray when placed, else zeros.

Finger opening: :func:`finger_opening` reads it from the arm's joint state. The joints an arm
reports after its planning group (``describe_arm().joint_names``) are its gripper's; the opening is
their sum (a Panda's two prismatic finger joints each measure one finger's travel from the centre).
An arm that says its opening itself (a ``gripper_opening()`` method returning a finite number, as
``ros.arm_client.RosArm`` has: its gripper joint and GripperCommand's ratio) is asked that instead.
An arm that reports neither cannot be re-read: the grasp is then judged from the close's result alone
and the holds after the lift and the carry are taken as kept (the camera's check at the end still
decides success).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from core.arm import Arm, ArmDescription, GripperResult, TrajectoryResult
from core.camera_pose import CameraPoseError, ReportsCameraPose
from core.cell import (
    Box,
    Camera,
    CellLayout,
    ExecutionStep,
    FailureKind,
    Fixture,
    LiftPlanner,
    PhaseCallback,
    PickOutcome,
    PickTarget,
    StepCallback,
)
from core.frames import RGBDFrame
from core.grasp import PICK_PHASES, PickPhase, PickPlan
from core.pointcloud import depth_to_points, valid_depth_mask
from core.trajectory import JointTrajectory, MotionSegment, PickMotion
from manipulation.motion.pick import ArmReach
from manipulation.motion.timing import time_path

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

APPROACH, GRASP, LIFT, CARRY, PLACE, RETREAT = PICK_PHASES

PLACE_DROP_HEIGHT_M = 0.10
"""The default release point's height above the tray floor (the sim's ``PLACE_DROP_HEIGHT_M``)."""
PLACE_SLOT_SPACING_M = 0.065
"""The default release points' 3x3 grid spacing over the tray (the sim's)."""
PLACE_SLOT_CLEAR_M = 0.03
"""A slot counts as taken when the latest frame shows something in the tray within this of it."""
PLACE_SLOT_OFFSETS: tuple[tuple[int, int], ...] = ((0, 0), (-1, -1), (1, 1), (-1, 1), (1, -1), (0, -1), (0, 1),
                                                   (-1, 0), (1, 0))
"""The slots in the order they are used: the centre first, then the corners, then the edges (the sim's)."""

PlacePositions = Callable[[], npt.ArrayLike]
"""() -> where the gripper centre goes to release the next object (world, metres)."""


@dataclass(frozen=True)
class SensedConfig:
    """The thresholds of :func:`execute_sensed`'s rules (see the module docstring)."""

    start_tolerance_rad: float = 0.01
    """How far (any joint) the motion's first sample may be from the arm: what a trajectory
    controller's start tolerance allows (the sim's arm rejects beyond the same)."""
    min_held_width_m: float = 0.002
    """Fingers closer than this hold nothing: the thinnest object a parallel gripper is asked to take
    is several times wider, while fully closed fingers read a hair above zero."""
    kept_width_fraction: float = 0.5
    """After the lift (and after the carry) the fingers must still be at least this share of the
    width they held before: a held object may turn and settle deeper between the squeezing fingers (a
    soft or rounded one by a quarter of its width), one that is lost lets them close nearly fully, and
    they close fast (a settle hold is enough for that)."""
    settle_s: float = 0.2
    """The arm holds this long after the lift and after the carry before the fingers are re-read: an
    object that slips out takes a moment to leave and the squeezing fingers a moment to follow it."""
    place_settle_s: float = 0.5
    """The arm holds this long after the retreat before the camera looks: a dropped object bounces and
    rolls before it rests."""
    depth_change_m: float = 0.004
    """A pixel's depth must change by at least this to count as changed: well above a depth camera's
    frame-to-frame noise at the table, well below the thinnest object's height."""
    gone_fraction: float = 0.5
    """This share of the target mask's pixels must see deeper for the object to be gone: the mask's
    rim sees the table behind the object's edge in both frames, and a knocked object may still cover a
    corner of its old spot."""
    floor_clearance_m: float = 0.005
    """Points within this of the tray floor are floor, not an object: above depth noise at the floor,
    below the thinnest object lying in the tray."""
    tray_height_m: float = 0.30
    """Points up to this above the tray floor count as in the tray: taller than any object standing
    in it, below where the arm's home pose hangs (whose links are masked out as fixtures anyway)."""
    min_new_tray_points: int = 40
    """At least this many changed pixels in the tray make something new there: a small object at the
    tray's distance covers a few hundred, depth speckle or a shadow's edge a handful."""
    bridge_max_rad: float = 0.3
    """The widest gap (any joint) a joint-space line may bridge between where the arm is and where a
    planned segment starts: a guarded stop a few centimetres short is far below it; beyond it the
    straight joint line would stray from the checked path."""
    bridge_speed_rad_s: float = 0.3
    """Joint speed cap of such a bridge: slow, since it was not checked against the scene."""
    recovery_lift_m: float = 0.10
    """How far up the hand backs off after a failure (when the pipeline gave a lift planner)."""


@dataclass(frozen=True)
class Placement:
    """What the second look at the cell saw: whether the target left its spot and something new is in the tray."""

    gone: bool
    arrived: bool
    gone_fraction: float
    """Share of the target mask's valid pixels that now see deeper (or nothing)."""
    new_tray_points: int
    """Pixels that now see something new in the tray."""
    depth_ratio: float
    """The global depth-scale ratio of the new frame to the old (divided out before comparing)."""
    new_centroid: FloatArray = field(default_factory=lambda: np.zeros(3))
    """Where the new points in the tray are (world), zeros when there are none."""

    def describe(self) -> str:
        return (f"{self.gone_fraction:.0%} of the target's pixels see deeper, {self.new_tray_points} new points "
                f"in the tray")


# ----------------------------------------------------------------------------------------- sensing helpers
def finger_opening(joint_names: Sequence[str], positions: npt.ArrayLike, planning_joints: Sequence[str]) -> float | None:
    """The gripper's opening (m) from an arm's joint state: the sum of the joints it reports beyond its
    planning group (a Panda's two finger joints each measure one finger's travel from the centre).
    None when it reports none."""
    q = np.asarray(positions, dtype=np.float64).reshape(-1)
    planning = set(planning_joints)
    fingers = [i for i, name in enumerate(joint_names) if name not in planning and i < q.size]
    if not fingers:
        return None
    return float(np.sum(q[fingers]))


def tray_region(layout: CellLayout) -> tuple[Box, float] | None:
    """The layout's tray box (the named region whose name contains "tray") and its floor's height: the
    top of the tray fixture under the box's centre (the floor slab; walls are not under the centre),
    else the box's bottom or the table, whichever is higher. None when the layout names no tray."""
    box = next((b for name, b in layout.named_regions().items() if "tray" in name.lower()), None)
    if box is None:
        return None
    (x0, y0, z0), (x1, y1, _) = box
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    under = [f.hi[2] for f in layout.fixtures()
             if f.kind == "tray" and f.lo[0] <= cx <= f.hi[0] and f.lo[1] <= cy <= f.hi[1]]
    table = float(layout.table_height)
    floor = max(under) if under else max(float(z0), table if np.isfinite(table) else float(z0))
    return box, float(floor)


def _inside_any(points: FloatArray, boxes: Sequence[Box]) -> BoolArray:
    inside = np.zeros(points.shape[:-1], dtype=bool)
    with np.errstate(invalid="ignore"):
        for lo, hi in boxes:
            inside |= np.all(points >= np.asarray(lo), axis=-1) & np.all(points <= np.asarray(hi), axis=-1)
    return inside


def _in_tray(points: FloatArray, layout: CellLayout, config: SensedConfig, clearance_m: float) -> BoolArray:
    """Points inside the tray's footprint, between ``clearance_m`` and ``tray_height_m`` above its
    floor, outside every fixture box (robot links at their current joints, tray walls and floor)."""
    region = tray_region(layout)
    if region is None:
        return np.zeros(points.shape[:-1], dtype=bool)
    ((x0, y0, _), (x1, y1, _)), floor = region
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    with np.errstate(invalid="ignore"):
        inside = (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1)
        inside &= (z >= floor + clearance_m) & (z <= floor + config.tray_height_m)
    return inside & ~_inside_any(points, layout.fixture_boxes())


def depth_ratio(before: RGBDFrame, after: RGBDFrame) -> float:
    """The global depth-scale ratio of ``after`` to ``before``: the median per-pixel ratio where both
    see something (the static scene is nearly every pixel); 1 when they share no valid pixel."""
    b = np.asarray(before.depth, dtype=np.float64)
    a = np.asarray(after.depth, dtype=np.float64)
    both = valid_depth_mask(b) & valid_depth_mask(a)
    if not both.any():
        return 1.0
    ratio = float(np.median(a[both] / b[both]))
    return ratio if np.isfinite(ratio) and ratio > 0.0 else 1.0


def observe_placement(
    before: RGBDFrame, after: RGBDFrame, mask: BoolArray, layout: CellLayout, config: SensedConfig | None = None
) -> Placement:
    """Compare the frame a target was seen in with a later one of the same fixed camera (the rule in the
    module docstring): has the object left its spot, and has something new come to lie in the tray?"""
    cfg = config or SensedConfig()
    if before.depth.shape != after.depth.shape or mask.shape != before.depth.shape:
        raise ValueError(f"frames {before.depth.shape} / {after.depth.shape} and mask {mask.shape} differ in size")
    ratio = depth_ratio(before, after)
    old = np.asarray(before.depth, dtype=np.float64)
    new = np.asarray(after.depth, dtype=np.float64) / ratio
    old_valid, new_valid = valid_depth_mask(old), valid_depth_mask(new)
    with np.errstate(invalid="ignore"):
        deeper = ~new_valid | (new - old >= cfg.depth_change_m)
        nearer = new_valid & (~old_valid | (old - new >= cfg.depth_change_m))
    spot = mask & old_valid
    fraction = float(np.count_nonzero(deeper & spot) / np.count_nonzero(spot)) if spot.any() else 0.0
    points, _ = depth_to_points(replace(after, depth=new.astype(np.float32)))
    fresh = nearer & _in_tray(points, layout, cfg, cfg.floor_clearance_m)
    count = int(np.count_nonzero(fresh))
    centroid = points[fresh].mean(axis=0) if count else np.zeros(3)
    return Placement(
        gone=bool(spot.any() and fraction >= cfg.gone_fraction),
        arrived=count >= cfg.min_new_tray_points,
        gone_fraction=fraction,
        new_tray_points=count,
        depth_ratio=ratio,
        new_centroid=np.asarray(centroid, dtype=np.float64),
    )


# ----------------------------------------------------------------------------------------- the executor
class _Stopped(Exception):
    pass


class _PhaseFailure(Exception):
    def __init__(self, phase: PickPhase, reason: str, kind: FailureKind, *, recover: bool = True) -> None:
        super().__init__(reason)
        self.phase: PickPhase = phase
        self.reason = reason
        self.kind: FailureKind = kind
        self.recover = recover


CONTACT_FAILURES: dict[PickPhase, FailureKind] = {
    APPROACH: "collision_on_approach", GRASP: "collision_on_approach", LIFT: "slipped_on_lift",
    CARRY: "dropped_in_carry", PLACE: "missed_tray",
}
"""The failure of a contact on an unguarded segment, by phase (the sim's kind for that phase)."""


class _SensedRun:
    """State of one sensed execution."""

    def __init__(self, arm: Arm, plan: PickPlan, on_step: StepCallback | None, on_phase: PhaseCallback | None,
                 stop: threading.Event | None, config: SensedConfig) -> None:
        self.arm = arm
        self.plan = plan
        self.on_step = on_step
        self.on_phase = on_phase
        self.stop = stop
        self.config = config
        self.description: ArmDescription = arm.describe_arm()
        self.planning = tuple(self.description.joint_names)
        self.phase: PickPhase = APPROACH
        self.completed: list[PickPhase] = []
        self.elapsed_s = 0.0
        self.moved = False
        self.last_opening = float("nan")
        self.notes: list[str] = []

    # ------------------------------------------------------------------ state
    def state(self) -> tuple[list[str], FloatArray]:
        return list(self.arm.joint_names()), np.asarray(self.arm.joint_positions(), dtype=np.float64)

    def arm_joints(self) -> FloatArray:
        names, q = self.state()
        index = {name: i for i, name in enumerate(names)}
        if all(n in index for n in self.planning):
            return np.array([q[index[n]] for n in self.planning])
        return q[: len(self.planning)]

    def read_opening(self, names: Sequence[str], q: FloatArray) -> float | None:
        own = getattr(self.arm, "gripper_opening", None)
        if callable(own):
            width = own()
            if isinstance(width, float | int) and np.isfinite(width):
                return float(width)
        return finger_opening(names, q, self.planning)

    def opening(self) -> float | None:
        """The fingers' opening re-read from the arm (None when it reports no finger joints)."""
        names, q = self.state()
        width = self.read_opening(names, q)
        if width is not None:
            self.last_opening = width
        return width

    def report(self) -> None:
        if self.on_step is None:
            return
        names, q = self.state()
        width = self.read_opening(names, q)
        self.on_step(ExecutionStep(phase=self.phase, sim_time_s=self.elapsed_s, joint_names=names,
                                   joint_positions=q, gripper_width=float(width if width is not None
                                                                          else self.last_opening)))

    def enter(self, phase: PickPhase) -> None:
        self.phase = phase
        if self.on_phase is not None:
            self.on_phase(phase)

    def done(self, phase: PickPhase) -> None:
        self.completed.append(phase)

    def check_stop(self) -> None:
        if self.stop is not None and self.stop.is_set():
            self.arm.stop_motion()
            raise _Stopped()

    # ------------------------------------------------------------------ motion
    def follow(self, trajectory: JointTrajectory, *, guarded: bool = False, what: str = "") -> TrajectoryResult:
        """Run one trajectory; raises for stopped, aborted and rejected, returns succeeded or contact."""
        self.check_stop()
        result = self.arm.follow_trajectory(trajectory, guarded=guarded, stop=self.stop)
        self.elapsed_s += float(result.time_s)
        if result.status != "rejected":
            self.moved = True
        self.report()
        if result.status == "stopped":
            self.arm.stop_motion()
            raise _Stopped()
        self.check_stop()
        if result.status == "aborted":
            self.arm.stop_motion()
            raise _PhaseFailure(self.phase, f"the arm's controller gave up on {what or 'the motion'}: {result.reason}",
                                "arm_fault", recover=False)
        if result.status == "rejected":
            raise _PhaseFailure(self.phase, f"the arm refused {what or 'the motion'}: {result.reason}", "no_motion")
        return result

    def bridge_to(self, start: FloatArray, names: Sequence[str]) -> None:
        """Join where the arm is to ``start`` with a slow joint line (see ``bridge_max_rad``)."""
        q = self.arm_joints()
        gap = float(np.max(np.abs(start - q)))
        if gap <= self.config.start_tolerance_rad:
            return
        if self.phase in (APPROACH, GRASP, LIFT):
            raise _PhaseFailure(self.phase, f"the next segment starts {gap:.3f} rad from where the arm is (after a "
                                            "guarded stop, no lift was planned from there): plan it again", "no_motion")
        if gap > self.config.bridge_max_rad:
            raise _PhaseFailure(self.phase, f"the next segment starts {gap:.3f} rad from where the arm is, too far "
                                            "to join: plan it again", "no_motion")
        n = len(names)
        accel = np.asarray(self.description.max_acceleration, dtype=np.float64)
        accel = accel if accel.shape == (n,) else np.full(n, 5.0)
        line = time_path(names, np.vstack([q, start]), np.full(n, self.config.bridge_speed_rad_s), 0.25 * accel)
        result = self.follow(line, what="the line joining the arm to the next segment")
        if result.status == "contact":
            raise _PhaseFailure(self.phase, f"the arm met contact joining the next segment: {result.reason}",
                                CONTACT_FAILURES.get(self.phase, "missed_tray"))

    def segment(self, segment: MotionSegment) -> TrajectoryResult:
        self.bridge_to(segment.trajectory.start, segment.trajectory.joint_names)
        return self.follow(segment.trajectory, guarded=segment.guarded, what=f"the segment {segment.label!r}")

    def hold(self, duration_s: float) -> None:
        """Hold where the arm is for ``duration_s`` (a two-sample trajectory that stays put)."""
        if duration_s <= 0.0:
            return
        q = self.arm_joints()
        zeros = np.zeros((2, q.size))
        self.follow(JointTrajectory(self.planning, np.array([0.0, duration_s]), np.vstack([q, q]), zeros, zeros),
                    what="holding still")

    def gripper(self, width_m: float) -> GripperResult:
        self.check_stop()
        started = time.perf_counter()
        result = self.arm.command_gripper(width_m, self.plan.close_force_n, stop=self.stop)
        self.elapsed_s += time.perf_counter() - started
        self.last_opening = float(result.position_m)
        self.report()
        self.check_stop()
        return result

    def recover(self, lift_from: LiftPlanner | None, open_width: float) -> None:
        """After a failure: open the gripper and, with a lift planner, back off straight up (best effort)."""
        try:
            started = time.perf_counter()
            self.arm.command_gripper(open_width, self.plan.close_force_n)
            self.elapsed_s += time.perf_counter() - started
            if lift_from is not None:
                up = lift_from(self.arm_joints(), self.config.recovery_lift_m, open_width)
                if up is not None:
                    self.elapsed_s += float(self.arm.follow_trajectory(up.trajectory, guarded=False).time_s)
        except Exception:  # recovery is best effort: the failure being reported is the one that counts
            pass


def _segments(motion: PickMotion, phase: PickPhase, start: int, stop: int) -> list[MotionSegment]:
    return [s for s in motion.segments[start:stop] if s.phase == phase]


def execute_sensed(
    arm: Arm,
    camera: Camera,
    layout: CellLayout,
    plan: PickPlan,
    target: PickTarget,
    motion: PickMotion,
    *,
    on_step: StepCallback | None = None,
    on_phase: PhaseCallback | None = None,
    stop: threading.Event | None = None,
    lift_from: LiftPlanner | None = None,
    config: SensedConfig | None = None,
) -> PickOutcome:
    """Run ``motion`` (planned and checked for ``plan``) on ``arm`` and judge it from the finger joints
    and a second frame of ``camera`` against ``target.frame`` (the rules are the module docstring's).
    Never raises for a failed pick: the outcome says which phase failed and why."""
    cfg = config or SensedConfig()
    run = _SensedRun(arm, plan, on_step, on_phase, stop, cfg)
    open_width = float(min(plan.open_width, run.description.gripper_max_opening_m))
    grasped = held = in_tray = False
    final = np.zeros(3)

    def outcome(failed: PickPhase | None, reason: str, kind: FailureKind | None = None) -> PickOutcome:
        if run.notes and kind != "stopped":
            reason = f"{reason} ({'; '.join(run.notes)})"
        return PickOutcome(
            success=bool(failed is None and grasped and held and in_tray),
            grasped=grasped,
            held_after_carry=held,
            in_tray=in_tray,
            failed_phase=failed,
            reason=reason,
            phases_completed=list(run.completed),
            sim_seconds=run.elapsed_s,
            object_final_position=np.asarray(final, dtype=np.float64),
            failure=kind,
            picked_object=None,
            target_label=target.label,
        )

    segments = motion.segments
    close, release = motion.close_after, motion.open_after
    run.enter(APPROACH)
    if not 0 <= close < release < len(segments):
        return outcome(APPROACH, f"the motion's grasp and release ({close}, {release}) do not fit its "
                                 f"{len(segments)} segments: plan it again", "no_motion")
    first = segments[0].trajectory
    if tuple(first.joint_names) != run.planning:
        return outcome(APPROACH, f"the motion names {first.joint_names}, the arm plans {run.planning}: plan it again",
                       "no_motion")
    offset = float(np.max(np.abs(first.start - run.arm_joints())))
    if offset > cfg.start_tolerance_rad:
        return outcome(APPROACH, f"the motion does not start where the arm is ({offset:.3f} rad away): plan it again",
                       "no_motion")

    try:
        # ---- approach: open, the free motion, the guarded line in (a contact there ends it)
        run.gripper(open_width)
        stopped_short = False
        for segment in segments[: close + 1]:
            result = run.segment(segment)
            if result.status != "contact":
                continue
            if not segment.guarded:
                raise _PhaseFailure(APPROACH, f"collision on approach: the arm met contact on {segment.label!r}: "
                                              f"{result.reason}", "collision_on_approach")
            stopped_short = True
            run.notes.append(f"the approach stopped on contact: {result.reason}")
            break
        run.done(APPROACH)

        # ---- grasp: the close must end short of its goal, on something wider than min_held_width_m
        run.enter(GRASP)
        closed = run.gripper(0.0)
        width = run.opening()
        width = float(closed.position_m) if width is None else width
        if closed.reached_goal or min(width, float(closed.position_m)) < cfg.min_held_width_m:
            raise _PhaseFailure(GRASP, f"gripper closed fully ({width * 1000:.1f} mm): nothing between the fingers",
                                "nothing_grasped")
        run.done(GRASP)

        # ---- lift (from where the arm is after a guarded stop), then the fingers re-read
        run.enter(LIFT)
        lift = _segments(motion, LIFT, close + 1, release + 1)
        if stopped_short and lift_from is not None and lift:
            q_now = run.arm_joints()
            if float(np.max(np.abs(lift[0].trajectory.start - q_now))) > cfg.start_tolerance_rad:
                from_here = lift_from(q_now, plan.lift_height, width)
                if from_here is not None:
                    lift = [from_here]
        for segment in lift:
            if run.segment(segment).status == "contact":
                raise _PhaseFailure(LIFT, "object slipped on lift: the arm met contact on the way up", "slipped_on_lift")
        run.hold(cfg.settle_s)
        lifted = run.opening()
        if lifted is not None and (lifted < cfg.min_held_width_m or lifted < cfg.kept_width_fraction * width):
            raise _PhaseFailure(LIFT, f"object slipped on lift: the fingers closed from {width * 1000:.1f} to "
                                      f"{lifted * 1000:.1f} mm", "slipped_on_lift")
        grasped = True
        held_width = width if lifted is None else lifted
        run.done(LIFT)

        # ---- carry, then the fingers re-read
        run.enter(CARRY)
        for segment in _segments(motion, CARRY, close + 1, release + 1):
            if run.segment(segment).status == "contact":
                raise _PhaseFailure(CARRY, "object dropped during carry: the arm met contact", "dropped_in_carry")
        run.hold(cfg.settle_s)
        carried = run.opening()
        if carried is not None and (carried < cfg.min_held_width_m or carried < cfg.kept_width_fraction * held_width):
            raise _PhaseFailure(CARRY, f"object dropped during carry: the fingers closed from {held_width * 1000:.1f} "
                                       f"to {carried * 1000:.1f} mm", "dropped_in_carry")
        held = True
        run.done(CARRY)

        # ---- place: down, open
        run.enter(PLACE)
        for segment in _segments(motion, PLACE, close + 1, release + 1):
            if run.segment(segment).status == "contact":
                raise _PhaseFailure(PLACE, "missed the tray: the arm met contact on the way down", "missed_tray")
        run.gripper(open_width)
        run.done(PLACE)

        # ---- retreat, settle, look again
        run.enter(RETREAT)
        for segment in segments[release + 1:]:
            result = run.segment(segment)
            if result.status == "contact":
                run.arm.stop_motion()
                run.notes.append(f"the retreat stopped on contact: {result.reason}")
                break
        run.hold(cfg.place_settle_s)
        try:
            seen = observe_placement(target.frame, camera.capture(), target.mask, layout, cfg)
        except Exception as error:  # no second look, no placement: the pick is not confirmed
            return outcome(PLACE, f"could not look at the tray again ({type(error).__name__}: {error}): "
                                  "the placement is not confirmed", "missed_tray")
        if seen.arrived and (seen.gone or target.any_object):
            in_tray = True
            final = seen.new_centroid
            run.done(RETREAT)
            return outcome(None, f"placed in the tray ({seen.describe()})")
        if seen.gone:
            return outcome(PLACE, f"missed the tray: the target left its spot but nothing new is in the tray "
                                  f"({seen.describe()})", "missed_tray")
        grasped = held = False  # whatever the fingers held, it was not the target
        if seen.arrived:
            return outcome(GRASP, f"the target is still at its spot and something else is in the tray: the fingers "
                                  f"held another object ({seen.describe()})", "nothing_grasped")
        return outcome(PLACE, f"missed the tray: the target is still at its spot and nothing new is in the tray "
                              f"({seen.describe()})", "missed_tray")
    except _Stopped:
        return outcome(run.phase, "stopped by operator", "stopped")
    except _PhaseFailure as f:
        if run.moved and f.recover:
            run.recover(lift_from, open_width)
        return outcome(f.phase, f.reason, f.kind)


# ----------------------------------------------------------------------------------------- the composed cell
class ComposedCell:
    """A :class:`core.cell.WorkCell` made of a camera, a layout and an arm; picks run by :func:`execute_sensed`.

    place_positions: where each release goes; default :meth:`default_place_position` (the tray's slot
    grid, skipping slots the latest frame shows taken). The parts may be one object (the sim's world
    is all three); each part's ``close`` runs once.
    """

    def __init__(
        self,
        camera: Camera,
        layout: CellLayout,
        arm: Arm,
        *,
        place_positions: PlacePositions | None = None,
        config: SensedConfig | None = None,
    ) -> None:
        self.camera = camera
        self.layout = layout
        self.arm = arm
        self.config = config or SensedConfig()
        self._place_positions = place_positions
        self._lock = threading.Lock()
        self._reach: ArmReach | None = None
        self._latest: RGBDFrame | None = None
        self._next_slot = 0

    # ------------------------------------------------------------------ camera
    def capture(self) -> RGBDFrame:
        """A fresh frame from the camera (kept as the latest: the default place position reads it)."""
        frame = self.camera.capture()
        with self._lock:
            self._latest = frame
        return frame

    def report_camera_pose(self, cam_to_world: npt.ArrayLike | None) -> None:
        """Pass a camera pose to the camera (``core.camera_pose.ReportsCameraPose``); a camera that
        cannot take one is a :class:`core.camera_pose.CameraPoseError`."""
        if not isinstance(self.camera, ReportsCameraPose):
            raise CameraPoseError(f"this cell's camera ({type(self.camera).__name__}) cannot take a camera pose")
        self.camera.report_camera_pose(cam_to_world)

    # ------------------------------------------------------------------ layout
    @property
    def table_height(self) -> float:
        return self.layout.table_height

    def fixtures(self) -> tuple[Fixture, ...]:
        return self.layout.fixtures()

    def fixture_boxes(self) -> tuple[Box, ...]:
        return self.layout.fixture_boxes()

    def named_regions(self) -> dict[str, Box]:
        return self.layout.named_regions()

    # ------------------------------------------------------------------ arm
    def describe_arm(self) -> ArmDescription:
        return self.arm.describe_arm()

    def joint_names(self) -> list[str]:
        return self.arm.joint_names()

    def joint_positions(self) -> FloatArray:
        return self.arm.joint_positions()

    def robot_description(self) -> Path:
        return self.arm.robot_description()

    def reachability_check(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        """The motion stack's answer from the arm's URDF and the layout's fixtures (``ArmReach``, made on first use)."""
        with self._lock:
            if self._reach is None:
                self._reach = ArmReach(self.arm.describe_arm(), self.layout.fixtures(), self.layout.table_height)
            reach = self._reach
        return reach(pose)

    def place_position(self) -> FloatArray:
        if self._place_positions is not None:
            return np.asarray(self._place_positions(), dtype=np.float64).reshape(3)
        return self.default_place_position()

    def default_place_position(self) -> FloatArray:
        """PLACE_DROP_HEIGHT_M above the tray floor on a 3x3 grid about the tray region's centre: the
        first slot (centre first) where the latest frame through this cell shows nothing in the tray
        within PLACE_SLOT_CLEAR_M; with no frame yet, the centre; with every slot taken, the next in
        turn. Judged from the camera only (no ground truth): the frame after each pick shows what it left."""
        region = tray_region(self.layout)
        if region is None:
            raise RuntimeError("the cell's layout names no tray region to place into")
        ((x0, y0, _), (x1, y1, _)), floor = region
        centre = np.array([(x0 + x1) / 2.0, (y0 + y1) / 2.0])
        slots = [centre + PLACE_SLOT_SPACING_M * np.array(o, dtype=np.float64) for o in PLACE_SLOT_OFFSETS]
        with self._lock:
            frame = self._latest
        if frame is None:
            xy = slots[0]
        else:
            points, _ = depth_to_points(frame)
            # a higher clearance than the tray check's: an uncorrected depth scale lifts the floor a little
            taken = points[_in_tray(points, self.layout, self.config, 3 * self.config.floor_clearance_m)][:, :2]
            free = [s for s in slots
                    if np.count_nonzero(np.linalg.norm(taken - s, axis=1) < PLACE_SLOT_CLEAR_M)
                    < self.config.min_new_tray_points]
            if free:
                xy = free[0]
            else:
                with self._lock:
                    xy, self._next_slot = slots[self._next_slot % len(slots)], self._next_slot + 1
        return np.array([xy[0], xy[1], floor + PLACE_DROP_HEIGHT_M])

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
        """Run the motion on the arm and judge it from the sensors (:func:`execute_sensed`); the second
        look goes through this cell's camera, so it becomes the latest frame."""
        return execute_sensed(self.arm, self, self.layout, plan, target, motion, on_step=on_step, on_phase=on_phase,
                              stop=stop, lift_from=lift_from, config=self.config)

    def close(self) -> None:
        """Close each part that has a ``close`` (once, when parts are one object)."""
        seen: set[int] = set()
        for part in (self.arm, self.camera, self.layout):
            closer = getattr(part, "close", None)
            if id(part) in seen or not callable(closer):
                continue
            seen.add(id(part))
            closer()
