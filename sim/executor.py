"""Runs a :class:`core.grasp.PickPlan` on the simulated Panda and judges it from physics.

The motion is planned, timed and checked before it gets here (``manipulation.motion`` and the
pipeline's twin check): this module runs its joint trajectories as a trajectory controller would, closes
and opens the gripper between them, and judges each phase from physics. Phases (``PICK_PHASES``):
approach (free motion to the pre-grasp pose, then a straight line along the approach direction to the
grasp pose), grasp (close until contact), lift (straight up by ``plan.lift_height``), carry (over to
above ``plan.place_position``), place (lower, open), retreat (up by ``plan.post_place_retreat``, then
home).

The free motion to the pre-grasp pose must touch nothing: a contact there is a collision and the pick
fails. The straight line in is a guarded move, as the clutter-removal protocol runs its hand (and as a
real arm's guarded approach does): at the first contact with something other than the target it stops
and closes there, and physics decides whether that still grasps the target. In a pile the fingers often
brush a neighbour on the way down; failing the pick for that would judge the arm by a stricter rule
than the free hand.

After a guarded stop short of the grasp the planned lift no longer starts where the arm is: the
caller's ``lift_from`` plans the line up from there. The outcome comes from the physics state only:
finger contacts, the object's height and its final resting place against the tray's footprint.
"""

from __future__ import annotations

import threading
from collections.abc import Collection, Mapping

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.cell import ExecutionStep, FailureKind, LiftPlanner, PhaseCallback, PickOutcome, StepCallback
from core.grasp import PICK_PHASES, PickPhase, PickPlan
from core.trajectory import JointTrajectory, MotionSegment, PickMotion
from manipulation.motion.timing import time_path
from sim.robot import FINGER_JOINTS, SIM_HZ, PandaArm
from sim.scene import TrayRegion, body_pose

FloatArray = npt.NDArray[np.float64]

STEP_REPORT_PERIOD_S = 0.05
HELD_DISTANCE_M = 0.08
START_TOLERANCE_RAD = 0.01
"""A motion must start where the arm is (as a trajectory controller rejects a goal that does not)."""
RECOVERY_SPEED_SCALE = 0.3
# Approach collision watch: contacts of links from this index on (forearm, wrist, hand, fingers;
# the base and shoulder rest on the table) with any body but the target, above this normal force.
COLLISION_WATCH_FIRST_LINK = 4
COLLISION_FORCE_N = 0.5
COLLISION_CHECK_EVERY = 2
# The target may move this much (or tilt this much) during the approach before it counts as knocked.
KNOCKED_DISTANCE_M = 0.02
KNOCKED_TILT_RAD = np.deg2rad(20.0)
APPROACH, GRASP, LIFT, CARRY, PLACE, RETREAT = PICK_PHASES


def body_name(client: int, body: int) -> str:
    try:
        name = p.getBodyInfo(body, physicsClientId=client)[1].decode()
    except p.error:
        name = ""
    return name or f"body {body}"


def held_bodies(arm: PandaArm, candidates: Collection[int]) -> set[int]:
    """The ``candidates`` both fingers touch: what the gripper holds."""
    touching = [
        {int(c[2]) for c in p.getContactPoints(bodyA=arm.body_id, linkIndexA=link, physicsClientId=arm.client)}
        for link in FINGER_JOINTS
    ]
    return touching[0] & touching[1] & set(candidates)


def arm_contacts(arm: PandaArm, bodies: list[int]) -> set[tuple[int, int]]:
    """The (link, body) pairs of the arm's forearm to fingers touching one of ``bodies`` now, above
    COLLISION_FORCE_N."""
    return {
        (int(c[3]), body)
        for body in bodies
        for c in p.getContactPoints(bodyA=arm.body_id, bodyB=body, physicsClientId=arm.client)
        if c[3] >= COLLISION_WATCH_FIRST_LINK and c[9] > COLLISION_FORCE_N
    }


def first_arm_contact(
    arm: PandaArm, bodies: list[int], *, holdable: Collection[int] = (), ignore: Collection[tuple[int, int]] = ()
) -> str | None:
    """The first contact of the arm's forearm, wrist, hand or fingers with one of ``bodies`` above
    COLLISION_FORCE_N, in words; None when there is none. What a real arm senses as a contact.

    holdable: the bodies the gripper may hold (the objects, not the table): while the fingers hold
    one of them, their contacts are what holding it feels like (the object, and the table it is
    lifted from), so only the other links count. ignore: (link, body) pairs not to count (the
    contacts a motion started in: moving away from them is how the arm gets free)."""
    fingers = set(FINGER_JOINTS) if holdable and held_bodies(arm, holdable) else set()
    for body in bodies:
        for c in p.getContactPoints(bodyA=arm.body_id, bodyB=body, physicsClientId=arm.client):
            link, force = c[3], c[9]
            if (link >= COLLISION_WATCH_FIRST_LINK and link not in fingers and force > COLLISION_FORCE_N
                    and (link, body) not in ignore):
                where = np.round(np.array(c[5]), 3).tolist()
                return f"link {link} touched {body_name(arm.client, body)} at {where} ({force:.1f} N)"
    return None


class _Stopped(Exception):
    pass


class _PhaseFailure(Exception):
    def __init__(self, phase: PickPhase, reason: str, kind: FailureKind) -> None:
        super().__init__(reason)
        self.phase: PickPhase = phase
        self.reason = reason
        self.kind: FailureKind = kind


class _Run:
    """State of one execution (one plan, one target)."""

    def __init__(
        self,
        arm: PandaArm,
        target_body: int,
        tray: TrayRegion,
        on_step: StepCallback | None,
        on_phase: PhaseCallback | None,
        stop: threading.Event | None,
    ) -> None:
        self.arm = arm
        self.client = arm.client
        self.target = target_body
        self.tray = tray
        self.on_step = on_step
        self.on_phase = on_phase
        self.stop = stop
        self.phase: PickPhase = APPROACH
        self._steps = 0
        self._every = max(1, round(STEP_REPORT_PERIOD_S * SIM_HZ))
        self.completed: list[PickPhase] = []
        n_bodies = p.getNumBodies(physicsClientId=self.client)
        ids = [p.getBodyUniqueId(i, physicsClientId=self.client) for i in range(n_bodies)]
        self.obstacles = [b for b in ids if b not in (arm.body_id, target_body)]
        self.watch_collisions = False
        self.collision: str | None = None
        self.guarded = False
        """On the guarded straight-line approach: the first obstacle contact ends the move, not the pick."""

    # ------------------------------------------------------------------ helpers
    def body_name(self, body: int) -> str:
        return body_name(self.client, body)

    def first_obstacle_contact(self) -> str | None:
        """The first contact between the hand / wrist links and a body other than the target."""
        return first_arm_contact(self.arm, self.obstacles)

    def tick(self) -> bool:
        self._steps += 1
        if self.watch_collisions and self.collision is None and self._steps % COLLISION_CHECK_EVERY == 0:
            self.collision = self.first_obstacle_contact()
            if self.collision is not None:
                return False
        if self.on_step is not None and self._steps % self._every == 0:
            self.on_step(
                ExecutionStep(
                    phase=self.phase,
                    sim_time_s=self.arm.sim_time_s,
                    joint_names=self.arm.joint_names(),
                    joint_positions=self.arm.joint_positions(),
                    gripper_width=self.arm.finger_width(),
                )
            )
        return not (self.stop is not None and self.stop.is_set())

    def enter(self, phase: PickPhase) -> None:
        self.phase = phase
        if self.on_phase is not None:
            self.on_phase(phase)

    def done(self, phase: PickPhase) -> None:
        self.completed.append(phase)

    def check(self, ok: bool) -> None:
        if self.stop is not None and self.stop.is_set():
            raise _Stopped()
        if self.collision is not None and self.watch_collisions:
            self.watch_collisions = False
            if self.guarded:
                return  # the guarded move ended at the contact; the caller closes there
            raise _PhaseFailure(self.phase, f"collision on approach: {self.collision}", "collision_on_approach")
        if not ok:
            raise _Stopped()

    def object_position(self) -> FloatArray:
        pos, _ = p.getBasePositionAndOrientation(self.target, physicsClientId=self.client)
        return np.array(pos)

    def object_aabb(self) -> tuple[FloatArray, FloatArray]:
        lo, hi = p.getAABB(self.target, -1, physicsClientId=self.client)
        return np.array(lo), np.array(hi)

    def finger_contacts(self) -> tuple[bool, bool]:
        out = []
        for link in FINGER_JOINTS:
            pts = p.getContactPoints(
                bodyA=self.arm.body_id, bodyB=self.target, linkIndexA=link, physicsClientId=self.client
            )
            out.append(len(pts) > 0)
        return out[0], out[1]

    def finger_bodies(self) -> set[int]:
        """The bodies (other than the arm) the fingers touch now."""
        bodies: set[int] = set()
        for link in FINGER_JOINTS:
            for c in p.getContactPoints(bodyA=self.arm.body_id, linkIndexA=link, physicsClientId=self.client):
                if c[2] != self.arm.body_id:
                    bodies.add(int(c[2]))
        return bodies

    def run(self, segment: MotionSegment) -> None:
        """Run one planned segment on the arm (a trajectory controller's goal)."""
        self.check(self.arm.run_trajectory(segment.trajectory, tick=self.tick))


def _joint_line(arm: PandaArm, goal: FloatArray) -> JointTrajectory:
    """A slow straight joint-space trajectory from where the arm is to ``goal`` (recovery only)."""
    names = arm.joint_names()[:7]
    lower, upper = arm.lower[:7], arm.upper[:7]
    goal = np.clip(goal, lower, upper)
    speed = np.full(7, 1.5)
    return time_path(names, np.vstack([arm.arm_positions(), goal]), speed, np.full(7, 5.0), speed_scale=RECOVERY_SPEED_SCALE)


def _segments(motion: PickMotion, phase: PickPhase, start: int, stop: int) -> list[MotionSegment]:
    return [s for s in motion.segments[start:stop] if s.phase == phase]


def execute_pick(
    arm: PandaArm,
    target_body: int,
    tray: TrayRegion,
    plan: PickPlan,
    target_object_id: int,
    motion: PickMotion,
    on_step: StepCallback | None = None,
    on_phase: PhaseCallback | None = None,
    stop: threading.Event | None = None,
    other_objects: Mapping[int, int] | None = None,
    lift_from: LiftPlanner | None = None,
) -> PickOutcome:
    """Run ``motion`` (planned for ``plan``) on pybullet body ``target_body`` (the world maps
    ``target_object_id`` to it); see the module docstring for the phases. Never raises for a failed
    pick: the outcome says which phase failed and why.

    other_objects: pybullet body -> object id of the objects the pick may take instead (clutter
    removal's rule, ``PickTarget.any_object``): when the fingers close on one of them and not on the
    target, the pick goes on with that object as its target. None: only the target counts."""
    run = _Run(arm, target_body, tray, on_step, on_phase, stop)
    picked = target_object_id
    t0 = arm.sim_time_s
    grasped = held = in_tray = False
    start_z = float(run.object_position()[2])
    notes: list[str] = []
    """What the pick did differently from the plan (a guarded stop, another object taken), for the reason."""

    def outcome(failed: PickPhase | None, reason: str, kind: FailureKind | None = None) -> PickOutcome:
        if notes and kind != "stopped":
            reason = f"{reason} ({'; '.join(notes)})"
        return PickOutcome(
            success=bool(failed is None and grasped and held and in_tray),
            grasped=grasped,
            held_after_carry=held,
            in_tray=in_tray,
            failed_phase=failed,
            reason=reason,
            phases_completed=list(run.completed),
            sim_seconds=arm.sim_time_s - t0,
            object_final_position=run.object_position(),
            failure=kind,
            picked_object=picked,
        )

    segments = motion.segments
    close, release = motion.close_after, motion.open_after
    offset = float(np.max(np.abs(segments[0].trajectory.start - arm.arm_positions())))
    if offset > START_TOLERANCE_RAD or not 0 <= close < release < len(segments):
        run.enter(APPROACH)
        return outcome(APPROACH, f"the motion does not start where the arm is ({offset:.3f} rad away): plan it again",
                       "no_motion")
    grasp_pose = motion.grasp_pose

    try:
        # ---- approach
        run.enter(APPROACH)
        start_pose = body_pose(run.client, target_body)
        run.check(arm.open_gripper(min(plan.open_width, 0.08), tick=run.tick))
        run.watch_collisions = True
        for segment in segments[:close]:
            run.run(segment)
        run.guarded = segments[close].guarded
        run.run(segments[close])
        run.check(True)
        run.watch_collisions = run.guarded = False
        short_m = 0.0
        if run.collision is not None:
            # stopped on contact: hold where the arm is, and say how far short of the grasp it stopped
            arm.hold_here()
            short_m = float(max(0.0, (grasp_pose[:3, 3] - arm.ee_pose()[:3, 3]) @ grasp_pose[:3, 2]))
            notes.append(f"the approach stopped {short_m * 100:.1f} cm short on contact: {run.collision}")
        now = body_pose(run.client, target_body)
        moved = float(np.linalg.norm(now[:3, 3] - start_pose[:3, 3]))
        tilt = float(np.arccos(np.clip(now[:3, 2] @ start_pose[:3, 2], -1.0, 1.0)))
        if moved > KNOCKED_DISTANCE_M or tilt > KNOCKED_TILT_RAD:
            raise _PhaseFailure(
                APPROACH,
                f"collision on approach: the hand pushed the target {moved * 100:.1f} cm / tilted it "
                f"{np.rad2deg(tilt):.0f} deg before closing",
                "collision_on_approach",
            )
        run.done(APPROACH)

        # ---- grasp
        run.enter(GRASP)
        run.check(arm.close_gripper(plan.close_force_n, tick=run.tick))
        if arm.finger_width() < 0.002:
            raise _PhaseFailure(GRASP, "gripper closed fully: nothing between the fingers", "nothing_grasped")
        may_take = other_objects or {}
        held_other = sorted(b for b in run.finger_bodies() if b in may_take)
        if not any(run.finger_contacts()) and held_other:
            run.target, picked = held_other[0], may_take[held_other[0]]
            start_z = float(run.object_position()[2])
            notes.append(f"the fingers closed on {run.body_name(run.target)}, not the target: took it instead")
        if not any(run.finger_contacts()):
            others = sorted({run.body_name(b) for b in run.finger_bodies()})
            what = f"on {', '.join(others)}, not the target" if others else "without touching anything"
            raise _PhaseFailure(GRASP, f"the fingers stopped closing {what}", "nothing_grasped")
        run.done(GRASP)

        # ---- lift
        run.enter(LIFT)
        lift = _segments(motion, LIFT, close + 1, release + 1)
        if short_m > 0.0 and lift_from is not None:
            from_here = lift_from(arm.arm_positions(), plan.lift_height, arm.finger_width())
            if from_here is not None:
                lift = [from_here]
        for segment in lift:
            run.run(segment)
        run.check(arm.hold(0.2, tick=run.tick))
        rise = float(run.object_position()[2]) - start_z
        left, right = run.finger_contacts()
        # Lifted with the hand is what counts here (a finger on it, still near the hand); whether the
        # hold survives the carry and the release is judged at the tray.
        near = float(np.linalg.norm(run.object_position() - arm.ee_pose()[:3, 3])) < HELD_DISTANCE_M
        grasped = bool(rise > 0.5 * plan.lift_height and (left or right) and near)
        if not grasped:
            raise _PhaseFailure(
                LIFT,
                f"object slipped on lift (rose {rise * 100:.1f} cm of {plan.lift_height * 100:.0f}; "
                f"finger contacts left={left} right={right})",
                "slipped_on_lift",
            )
        run.done(LIFT)

        # ---- carry
        run.enter(CARRY)
        for segment in _segments(motion, CARRY, close + 1, release + 1):
            run.run(segment)
        left, right = run.finger_contacts()
        dist = float(np.linalg.norm(run.object_position() - arm.ee_pose()[:3, 3]))
        held = bool((left or right) and dist < HELD_DISTANCE_M)
        if not held:
            raise _PhaseFailure(
                CARRY, f"object dropped during carry ({dist * 100:.1f} cm from the gripper)", "dropped_in_carry"
            )
        run.done(CARRY)

        # ---- place
        run.enter(PLACE)
        for segment in _segments(motion, PLACE, close + 1, release + 1):
            run.run(segment)
        run.check(arm.open_gripper(min(plan.open_width, 0.08), tick=run.tick))
        run.done(PLACE)

        # ---- retreat
        run.enter(RETREAT)
        for segment in segments[release + 1:]:
            run.run(segment)
        run.check(arm.hold(0.5, tick=run.tick))
        lo, hi = run.object_aabb()
        centre = (lo + hi) / 2.0
        in_tray = tray.holds(lo, hi)
        if not in_tray:
            return outcome(PLACE, f"missed the tray: object rests at {np.round(centre, 3).tolist()}", "missed_tray")
        run.done(RETREAT)
        return outcome(None, "placed in the tray")
    except _Stopped:
        return outcome(run.phase, "stopped by operator", "stopped")
    except _PhaseFailure as f:
        # Let go and back off so the world stays usable; failures here are not reported.
        try:
            arm.open_gripper(tick=run.tick)
            up = arm.ee_pose()
            up[2, 3] += 0.10
            res = arm.solve_ik(up, seed=arm.arm_positions())
            if res.ok:
                arm.run_trajectory(_joint_line(arm, res.joint_positions), tick=run.tick)
            arm.run_trajectory(_joint_line(arm, arm.home), tick=run.tick)
        except Exception:  # recovery is best effort: the failure being reported is the one that counts
            pass
        return outcome(f.phase, f.reason, f.kind)
