"""Runs a :class:`core.grasp.PickPlan` on the simulated Panda and judges it from physics.

Phases (``PICK_PHASES``): approach (free motion to the pre-grasp pose, then a straight line along
the approach direction to the grasp pose), grasp (close until contact), lift (straight up by
``plan.lift_height``), carry (over to above ``plan.place_position``), place (lower, open),
retreat (up by ``plan.post_place_retreat``, then home).

The free motion to the pre-grasp pose must touch nothing: a contact there is a collision and the pick
fails. The straight line in is a guarded move, as the clutter-removal protocol runs its hand (and as a
real arm's guarded approach does): at the first contact with something other than the target it stops
and closes there, and physics decides whether that still grasps the target. In a pile the fingers often
brush a neighbour on the way down; failing the pick for that would judge the arm by a stricter rule
than the free hand.

Every phase pose is IK-checked before the arm moves, so a plan with an unreachable pose fails at
that phase without touching anything. The outcome comes from the physics state only: finger
contacts, the object's height and its final resting place against the tray's footprint.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.cell import ExecutionStep, FailureKind, PhaseCallback, PickOutcome, StepCallback
from core.geometry import matrix_to_quat_xyzw, quat_xyzw_to_matrix, rotation_about_z
from core.grasp import PICK_PHASES, PickPhase, PickPlan
from sim.robot import FINGER_JOINTS, SIM_HZ, PandaArm
from sim.scene import TrayRegion, body_pose

FloatArray = npt.NDArray[np.float64]

STEP_REPORT_PERIOD_S = 0.05
APPROACH_SPEED_MPS = 0.25  # peak speeds of straight-line moves near objects
CARRY_SPEED_MPS = 0.50
WAYPOINT_SPACING_M = 0.01
PLACE_HOVER_M = 0.05
HELD_DISTANCE_M = 0.08
# Approach collision watch: contacts of links from this index on (forearm, wrist, hand, fingers;
# the base and shoulder rest on the table) with any body but the target, above this normal force.
COLLISION_WATCH_FIRST_LINK = 4
COLLISION_FORCE_N = 0.5
COLLISION_CHECK_EVERY = 2
# The target may move this much (or tilt this much) during the approach before it counts as knocked.
KNOCKED_DISTANCE_M = 0.02
KNOCKED_TILT_RAD = np.deg2rad(20.0)
APPROACH, GRASP, LIFT, CARRY, PLACE, RETREAT = PICK_PHASES


def _slerp(q0: FloatArray, q1: FloatArray, t: float) -> FloatArray:
    """Spherical interpolation of unit quaternions (xyzw), shortest path."""
    dot = float(np.dot(q0, q1))
    if dot < 0.0:
        q1, dot = -q1, -dot
    if dot > 0.9995:
        q = q0 + t * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = np.arccos(dot)
    return (np.sin((1 - t) * theta) * q0 + np.sin(t * theta) * q1) / np.sin(theta)


class _Stopped(Exception):
    pass


class _PhaseFailure(Exception):
    def __init__(self, phase: PickPhase, reason: str, kind: FailureKind) -> None:
        super().__init__(reason)
        self.phase: PickPhase = phase
        self.reason = reason
        self.kind: FailureKind = kind


def _with_rotation(position: npt.ArrayLike, rotation: FloatArray) -> FloatArray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = np.asarray(position, dtype=np.float64)
    return t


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
        try:
            name = p.getBodyInfo(body, physicsClientId=self.client)[1].decode()
        except p.error:
            name = ""
        return name or f"body {body}"

    def first_obstacle_contact(self) -> str | None:
        """The first contact between the hand / wrist links and a body other than the target."""
        for body in self.obstacles:
            for c in p.getContactPoints(bodyA=self.arm.body_id, bodyB=body, physicsClientId=self.client):
                link, force = c[3], c[9]
                if link >= COLLISION_WATCH_FIRST_LINK and force > COLLISION_FORCE_N:
                    where = np.round(np.array(c[5]), 3).tolist()
                    return f"link {link} touched {self.body_name(body)} at {where} ({force:.1f} N)"
        return None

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

    def ik_path(self, phase: PickPhase, poses: list[FloatArray], seed: FloatArray) -> list[FloatArray]:
        """IK for each pose (seeded by the previous answer); _PhaseFailure on the first miss."""
        qs: list[FloatArray] = []
        q = seed
        for pose in poses:
            res = self.arm.solve_ik(pose, seed=q)
            if not res.ok:
                xyz = np.round(pose[:3, 3], 3).tolist()
                raise _PhaseFailure(phase, f"no IK solution for the {phase} pose at {xyz}: {res.reason}", "no_ik")
            q = res.joint_positions
            qs.append(q)
        return qs

    @staticmethod
    def line(start: FloatArray, end: FloatArray) -> list[FloatArray]:
        """Poses along a straight line, rotation slerped from ``start`` to ``end``, about every
        WAYPOINT_SPACING_M (and every 10 degrees of rotation)."""
        d = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
        q0 = matrix_to_quat_xyzw(start[:3, :3])
        q1 = matrix_to_quat_xyzw(end[:3, :3])
        angle = 2.0 * float(np.arccos(np.clip(abs(float(np.dot(q0, q1))), 0.0, 1.0)))
        n = max(1, int(np.ceil(d / WAYPOINT_SPACING_M)), int(np.ceil(angle / np.deg2rad(10.0))))
        return [
            _with_rotation(start[:3, 3] + (end[:3, 3] - start[:3, 3]) * (i / n), quat_xyzw_to_matrix(_slerp(q0, q1, i / n)))
            for i in range(1, n + 1)
        ]

    def move_line(self, qs: list[FloatArray], length_m: float, speed_mps: float = APPROACH_SPEED_MPS) -> None:
        duration = max(0.4, 1.875 * length_m / speed_mps)
        self.check(self.arm.follow(qs, duration_s=duration, tick=self.tick))

    def lift_from_here(self, height_m: float, fallback: list[FloatArray]) -> list[FloatArray]:
        """The joint path straight up ``height_m`` from where the hand is now (after a guarded
        approach stopped short); ``fallback`` (the planned lift) when that path has no IK."""
        here = self.arm.ee_pose()
        top = here.copy()
        top[2, 3] += height_m
        try:
            return self.ik_path(LIFT, self.line(here, top), self.arm.arm_positions())
        except _PhaseFailure:
            return fallback


@dataclass
class _Motion:
    """A fully IK-planned pick: the poses and the joint paths of each segment."""

    grasp_pose: FloatArray
    lift_pose: FloatArray
    over_pose: FloatArray
    hover_pose: FloatArray
    place_pose: FloatArray
    retreat_pose: FloatArray
    q_pre: list[FloatArray]
    q_approach: list[FloatArray]
    q_lift: list[FloatArray]
    q_carry: list[FloatArray]
    q_place: list[FloatArray]
    q_retreat: list[FloatArray]


def _plan_motion(run: _Run, plan: PickPlan, rot: FloatArray, place_rot: FloatArray) -> _Motion:
    """IK every segment for one choice of grasp and place rotation (_PhaseFailure on a miss)."""
    arm = run.arm
    grasp_pose = _with_rotation(plan.grasp.pose[:3, 3], rot)
    pre_pose = _with_rotation(grasp_pose[:3, 3] - rot[:, 2] * plan.pre_grasp_distance, rot)
    lift_pose = _with_rotation(grasp_pose[:3, 3] + np.array([0.0, 0.0, plan.lift_height]), rot)
    place_pos = np.asarray(plan.place_position, dtype=np.float64)
    hover_pose = _with_rotation(place_pos + np.array([0.0, 0.0, PLACE_HOVER_M]), place_rot)
    over_z = max(lift_pose[2, 3], hover_pose[2, 3])
    over_pose = _with_rotation([place_pos[0], place_pos[1], over_z], place_rot)
    place_pose = _with_rotation(place_pos, place_rot)
    retreat_pose = _with_rotation(place_pos + np.array([0.0, 0.0, plan.post_place_retreat]), place_rot)
    q_pre = run.ik_path(APPROACH, [pre_pose], arm.home)
    q_approach = run.ik_path(APPROACH, run.line(pre_pose, grasp_pose), q_pre[-1])
    q_lift = run.ik_path(LIFT, run.line(grasp_pose, lift_pose), q_approach[-1])
    carry = run.line(lift_pose, over_pose)
    if over_z > hover_pose[2, 3] + 1e-6:
        carry += run.line(over_pose, hover_pose)
    q_carry = run.ik_path(CARRY, carry, q_lift[-1])
    q_place = run.ik_path(PLACE, run.line(hover_pose, place_pose), q_carry[-1])
    q_retreat = run.ik_path(RETREAT, run.line(place_pose, retreat_pose), q_place[-1])
    return _Motion(grasp_pose, lift_pose, over_pose, hover_pose, place_pose, retreat_pose,
                   q_pre, q_approach, q_lift, q_carry, q_place, q_retreat)


def _plan_best(run: _Run, plan: PickPlan) -> _Motion:
    """Plan the pick, also trying the grasp and the release turned 180 degrees about the approach
    axis (a parallel gripper is symmetric), and the release turned 90 degrees either way about the
    vertical (where it lands in the tray does not depend on its yaw), so wrist joint limits do not
    sink a good grasp.
    The first variant that plans wins (least wrist turn first); otherwise the failure that got
    furthest through the phases is raised."""
    rot = plan.grasp.pose[:3, :3]
    flip = rotation_about_z(np.pi)
    variants = []
    for r_grasp in (rot, rot @ flip):
        for extra in (0.0, np.pi / 2, -np.pi / 2):
            r_yaw = rotation_about_z(plan.place_yaw + extra)
            for r_place in (r_yaw @ r_grasp, r_yaw @ r_grasp @ flip):
                turn = float(np.arccos(np.clip((np.trace(r_grasp.T @ r_place) - 1) / 2, -1, 1)))
                variants.append((turn + (0.0 if extra == 0.0 else 1e-3), len(variants), r_grasp, r_place))
    variants.sort(key=lambda v: (v[0], v[1]))
    worst: _PhaseFailure | None = None
    for _, _, r_grasp, r_place in variants:
        try:
            return _plan_motion(run, plan, r_grasp, r_place)
        except _PhaseFailure as f:
            if worst is None or PICK_PHASES.index(f.phase) > PICK_PHASES.index(worst.phase):
                worst = f
    assert worst is not None
    raise worst


def execute_pick(
    arm: PandaArm,
    target_body: int,
    tray: TrayRegion,
    plan: PickPlan,
    target_object_id: int,
    on_step: StepCallback | None = None,
    on_phase: PhaseCallback | None = None,
    stop: threading.Event | None = None,
    other_objects: Mapping[int, int] | None = None,
) -> PickOutcome:
    """Execute ``plan`` on pybullet body ``target_body`` (the world maps ``target_object_id`` to
    it); see the module docstring for the phases. Never raises for a failed pick: the outcome
    says which phase failed and why.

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

    try:
        m = _plan_best(run, plan)
    except _PhaseFailure as f:
        run.enter(f.phase)
        return outcome(f.phase, f.reason, f.kind)

    try:
        # ---- approach
        run.enter(APPROACH)
        start_pose = body_pose(run.client, target_body)
        run.check(arm.open_gripper(min(plan.open_width, 0.08), tick=run.tick))
        run.watch_collisions = True
        run.check(arm.follow(m.q_pre, tick=run.tick))
        run.guarded = True
        run.move_line(m.q_approach, plan.pre_grasp_distance)
        run.check(True)
        run.watch_collisions = run.guarded = False
        short_m = 0.0
        if run.collision is not None:
            # stopped on contact: hold where the arm is, and say how far short of the grasp it stopped
            arm.hold_here()
            short_m = float(max(0.0, (m.grasp_pose[:3, 3] - arm.ee_pose()[:3, 3]) @ m.grasp_pose[:3, 2]))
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
        q_lift = m.q_lift
        if short_m > 0.0:
            q_lift = run.lift_from_here(plan.lift_height, fallback=m.q_lift)
        run.move_line(q_lift, plan.lift_height)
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
        carry_len = float(
            np.linalg.norm(m.over_pose[:3, 3] - m.lift_pose[:3, 3]) + (m.over_pose[2, 3] - m.hover_pose[2, 3])
        )
        run.move_line(m.q_carry, carry_len, CARRY_SPEED_MPS)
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
        run.move_line(m.q_place, PLACE_HOVER_M)
        run.check(arm.open_gripper(min(plan.open_width, 0.08), tick=run.tick))
        run.done(PLACE)

        # ---- retreat
        run.enter(RETREAT)
        run.move_line(m.q_retreat, plan.post_place_retreat)
        run.check(arm.follow([arm.home], tick=run.tick))
        run.check(arm.hold(0.5, tick=run.tick))
        lo, hi = run.object_aabb()
        centre = (lo + hi) / 2.0
        in_tray = bool(tray.contains_xy(centre, margin=0.01) and lo[2] < tray.top_z and hi[2] < tray.top_z + 0.15)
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
                arm.follow([res.joint_positions], tick=run.tick)
            arm.follow([arm.home], tick=run.tick)
        except Exception:  # recovery is best effort: the failure being reported is the one that counts
            pass
        return outcome(f.phase, f.reason, f.kind)
