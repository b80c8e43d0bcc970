"""The clutter protocol's free-floating Panda hand (VGN / GIGA): a parallel gripper with no arm.

One grasp, as their ``ClutterRemovalSim.execute_grasp`` runs it (with ``allow_contact=True``, as their
clutter-removal loop calls it):

1. **pre-grasp**: the hand appears :data:`PREGRASP_BACKOFF_M` (5 cm) back along the approach from the
   grasp pose, fingers fully open. If it overlaps anything there (an object, the table, the tray, the
   parked arm) the grasp fails (``collision_at_pregrasp``): nothing is moved.
2. **approach**: the hand moves in a straight line to the grasp pose, in 2 mm steps at 10 cm/s; it stops
   early at the first contact (and goes on to close there).
3. **grasp**: the fingers close (position control towards 0, :data:`FINGER_FORCE_N` per finger) for
   :data:`CLOSE_S`.
4. **retreat**: the hand moves :data:`RETREAT_M` (10 cm) back along the approach, or straight up when the
   approach is more than :data:`SIDE_APPROACH_DEG` (60 degrees) from vertical (a side grasp would
   otherwise drag the object along the table).
5. **success**: a finger touches an object and the opening is above :data:`SUCCESS_MIN_OPENING_FRACTION`
   (10%) of the maximum. The held object is the one touching the fingers (most contact points); the
   caller removes it (the protocol does). Then the hand is removed.

The protocol's scene upkeep after each grasp is here too: :func:`remove_object` (a grasped object leaves
the scene), :func:`wait_for_rest` and :func:`objects_outside_workspace` (their ``remove_and_wait``).

Differences from their code, all stated here: the hand is pybullet_data's own Panda hand (the links
``panda_hand``, both fingers and ``panda_grasptarget`` of ``franka_panda/panda.urdf``, the same model the
arm carries, with the same finger friction as :class:`sim.robot.PandaArm`), so a grasp pose means the same
thing for both hands (``core.geometry``'s gripper frame: origin at ``panda_grasptarget``, +Z approach,
+Y closing); the pre-grasp collision test is an overlap query (``getClosestPoints`` at distance 0) on the
spawned hand rather than the contact list of the last physics step; their success test counts any
contact of the hand, here it must be a finger on an object (a palm resting on the table is no grasp);
a removed object is parked far out of the camera's view (static, colliding with nothing) rather than
deleted, because a :class:`~sim.world.SimWorld` keeps every object id it was built with.

The hand moves through a fixed constraint on its base (maximum force :data:`CONSTRAINT_FORCE_N`, as
theirs), so it pushes objects as a real free hand would. Physics advances through the ``step`` callable
given (``SimWorld.step`` for a world, so its sim clock and the camera noise keys advance).
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.arm import ArmDescription
from core.cell import Box, Fixture, PickOutcome, PickTarget
from core.frames import RGBDFrame
from core.geometry import pose_to_xyzw
from core.grasp import PickPlan
from core.trajectory import PickMotion
from sim.robot import MAX_FINGER_WIDTH_M
from sim.scene import REST_ANGULAR_TOL, REST_CHECK_EVERY, REST_LINEAR_TOL, in_clutter_workspace, panda_urdf_path

if TYPE_CHECKING:
    from sim.world import SimWorld

FloatArray = npt.NDArray[np.float64]

HAND_TCP_OFFSET_M = 0.105
"""``panda_hand`` -> ``panda_grasptarget`` along the hand's +Z (panda.urdf's ``panda_grasptarget_hand``)."""
PREGRASP_BACKOFF_M = 0.05
RETREAT_M = 0.10
SIDE_APPROACH_DEG = 60.0
SUCCESS_MIN_OPENING_FRACTION = 0.10
FINGER_FORCE_N = 20.0
"""Per finger: the arm's default squeeze (``PickPlan.close_force_n`` 40 N over two fingers)."""
FINGER_LATERAL_FRICTION = 1.5
FINGER_SPINNING_FRICTION = 0.01
CONSTRAINT_FORCE_N = 300.0
MOVE_STEP_M = 0.002
MOVE_SPEED_MPS = 0.10
CLOSE_S = 0.5
SIM_DT_S = 1.0 / 240.0

HAND_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger", "panda_grasptarget")
HAND_JOINTS = ("panda_finger_joint1", "panda_finger_joint2", "panda_grasptarget_hand")
FINGER_LINKS: tuple[int, int] = (0, 1)
"""Link indices of the fingers in the hand body (joint order of :data:`HAND_JOINTS`)."""

HandFailure = Literal["collision_at_pregrasp", "nothing_grasped", "dropped_on_retreat"]
HandPhase = Literal["pregrasp", "approach", "grasp", "retreat"]
HAND_PHASES: tuple[HandPhase, ...] = ("pregrasp", "approach", "grasp", "retreat")


@dataclass
class HandOutcome:
    """What one free-hand grasp did, from physics.

    held_body: the pybullet body the fingers hold after the retreat (None unless ``success``).
    opening_m: the finger opening after the retreat. contact_on_approach: the hand touched something
    while moving in (allowed by the protocol; it stopped there and closed). steps: physics steps run.
    """

    success: bool
    failure: HandFailure | None
    failed_phase: HandPhase | None
    reason: str
    held_body: int | None = None
    opening_m: float = 0.0
    contact_on_approach: bool = False
    steps: int = 0


def _cache_dir() -> Path:
    folder = Path(tempfile.gettempdir()) / "pick-console-floating-hand"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def floating_hand_urdf() -> Path:
    """A URDF of the Panda hand alone (hand, two fingers, grasp target), cut from pybullet_data's
    panda.urdf with absolute mesh paths; written once to a cache folder (atomically, keyed by the
    source file's path, size and mtime)."""
    source = panda_urdf_path()
    st = source.stat()
    stamp = hashlib.sha1(f"{source.resolve()}|{st.st_size}|{st.st_mtime_ns}|v2".encode()).hexdigest()[:10]
    target = _cache_dir() / f"panda_hand-{stamp}.urdf"
    if target.is_file():
        return target
    root = ET.parse(source).getroot()
    robot = ET.Element("robot", {"name": "panda_hand"})
    for link in root.findall("link"):
        if link.attrib.get("name") in HAND_LINKS:
            for mesh in link.iter("mesh"):
                rel = mesh.attrib["filename"].removeprefix("package://")
                mesh.attrib["filename"] = str((source.parent / rel).resolve())
            if link.attrib["name"] == "panda_hand":
                # pybullet's base frame is the root link's inertial frame: put it at the link frame,
                # so that the base pose is the hand's frame (the mass stays; the inertia is panda.urdf's
                # placeholder anyway).
                for origin in link.findall("inertial/origin"):
                    origin.attrib["xyz"] = "0 0 0"
            robot.append(link)
    for joint in root.findall("joint"):
        if joint.attrib.get("name") in HAND_JOINTS:
            for mimic in joint.findall("mimic"):
                joint.remove(mimic)
            robot.append(joint)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=target.name, suffix=".part")
    with os.fdopen(fd, "w") as f:
        f.write(ET.tostring(robot, encoding="unicode"))
    os.replace(tmp, target)
    return target


def approach_angle_deg(grasp_pose: npt.ArrayLike) -> float:
    """Angle between the grasp's approach (+Z of the gripper frame) and straight down."""
    z = np.asarray(grasp_pose, dtype=np.float64)[:3, 2]
    return float(np.degrees(np.arccos(np.clip(-z[2] / max(float(np.linalg.norm(z)), 1e-12), -1.0, 1.0))))


def retreat_pose(grasp_pose: npt.ArrayLike) -> FloatArray:
    """The protocol's retreat: RETREAT_M back along the approach, or straight up for a side grasp."""
    pose = np.array(grasp_pose, dtype=np.float64)
    if approach_angle_deg(pose) > SIDE_APPROACH_DEG:
        pose[2, 3] += RETREAT_M
    else:
        pose[:3, 3] -= pose[:3, 2] * RETREAT_M
    return pose


def _base_pose(tcp_pose: FloatArray) -> tuple[list[float], list[float]]:
    """The hand body's base (``panda_hand``) pose for a gripper (``panda_grasptarget``) pose."""
    base = tcp_pose.copy()
    base[:3, 3] -= base[:3, 2] * HAND_TCP_OFFSET_M
    pos, quat = pose_to_xyzw(base)
    return [float(v) for v in pos], [float(v) for v in quat]


class FloatingHand:
    """The free hand in one pybullet client; one :meth:`execute` per grasp (the hand is loaded for it
    and removed afterwards, so the camera never sees it).

    step: advances physics by n steps (``SimWorld.step``); default ``p.stepSimulation`` n times.
    """

    def __init__(self, client: int, step: Callable[[int], None] | None = None) -> None:
        self.client = client
        self._step_fn = step
        self._urdf = floating_hand_urdf()
        self._steps = 0

    # ------------------------------------------------------------------ physics helpers
    def _step(self, n: int) -> None:
        if n <= 0:
            return
        if self._step_fn is not None:
            self._step_fn(n)
        else:
            for _ in range(n):
                p.stepSimulation(physicsClientId=self.client)
        self._steps += n

    def _bodies(self, exclude: int) -> list[int]:
        n = p.getNumBodies(physicsClientId=self.client)
        ids = [p.getBodyUniqueId(i, physicsClientId=self.client) for i in range(n)]
        return [b for b in ids if b != exclude]

    def _overlaps(self, hand: int) -> int | None:
        """A body the hand overlaps or touches now (an overlap query, no step needed), else None."""
        for body in self._bodies(hand):
            if p.getClosestPoints(hand, body, 0.0, physicsClientId=self.client):
                return body
        return None

    def _touching(self, hand: int) -> bool:
        return bool(p.getContactPoints(bodyA=hand, physicsClientId=self.client))

    def _opening(self, hand: int) -> float:
        states = p.getJointStates(hand, list(FINGER_LINKS), physicsClientId=self.client)
        return float(states[0][0] + states[1][0])

    def _command_fingers(self, hand: int, width: float) -> None:
        half = float(np.clip(width / 2.0, 0.0, MAX_FINGER_WIDTH_M / 2.0))
        p.setJointMotorControlArray(
            hand,
            list(FINGER_LINKS),
            p.POSITION_CONTROL,
            targetPositions=[half, half],
            forces=[FINGER_FORCE_N, FINGER_FORCE_N],
            positionGains=[0.05, 0.05],
            physicsClientId=self.client,
        )

    def _move(self, hand: int, constraint: int, start: FloatArray, end: FloatArray, abort_on_contact: bool) -> bool:
        """Move the hand's grasp frame in a straight line (constant orientation); True when it stopped
        early on a contact."""
        dist = float(np.linalg.norm(end[:3, 3] - start[:3, 3]))
        n = max(1, math.ceil(dist / MOVE_STEP_M))
        steps_per = max(1, round(dist / n / MOVE_SPEED_MPS / SIM_DT_S))
        pose = start.copy()
        for i in range(1, n + 1):
            pose[:3, 3] = start[:3, 3] + (end[:3, 3] - start[:3, 3]) * (i / n)
            pos, quat = _base_pose(pose)
            p.changeConstraint(constraint, pos, quat, maxForce=CONSTRAINT_FORCE_N, physicsClientId=self.client)
            self._step(steps_per)
            if abort_on_contact and self._touching(hand):
                return True
        return False

    def _held(self, hand: int, objects: Collection[int]) -> int | None:
        """The object body touching the fingers with the most contact points (None: none)."""
        counts: dict[int, int] = {}
        for link in FINGER_LINKS:
            for c in p.getContactPoints(bodyA=hand, linkIndexA=link, physicsClientId=self.client):
                if c[2] in objects:
                    counts[c[2]] = counts.get(c[2], 0) + 1
        return max(sorted(counts), key=lambda b: counts[b]) if counts else None

    # ------------------------------------------------------------------ one grasp
    def execute(self, grasp_pose: npt.ArrayLike, objects: Collection[int]) -> HandOutcome:
        """Run one grasp at ``grasp_pose`` (4x4 world pose of the gripper frame); ``objects`` are the
        bodies that count as graspable objects for the success test. Never raises for a failed grasp."""
        grasp = np.asarray(grasp_pose, dtype=np.float64)
        if grasp.shape != (4, 4) or not np.isfinite(grasp).all():
            raise ValueError("grasp_pose must be a finite 4x4 matrix")
        self._steps = 0
        pre = grasp.copy()
        pre[:3, 3] -= grasp[:3, 2] * PREGRASP_BACKOFF_M
        pos, quat = _base_pose(pre)
        hand = p.loadURDF(str(self._urdf), pos, quat, physicsClientId=self.client)
        constraint = -1
        try:
            for link in FINGER_LINKS:
                p.resetJointState(hand, link, MAX_FINGER_WIDTH_M / 2.0, 0.0, physicsClientId=self.client)
                p.changeDynamics(hand, link, lateralFriction=FINGER_LATERAL_FRICTION,
                                 spinningFriction=FINGER_SPINNING_FRICTION, physicsClientId=self.client)
            self._command_fingers(hand, MAX_FINGER_WIDTH_M)
            hit = self._overlaps(hand)
            if hit is not None:
                name = p.getBodyInfo(hit, physicsClientId=self.client)[1].decode() or f"body {hit}"
                return HandOutcome(False, "collision_at_pregrasp", "pregrasp",
                                   f"the hand overlaps {name} at the pre-grasp pose", opening_m=MAX_FINGER_WIDTH_M)
            constraint = p.createConstraint(
                hand, -1, -1, -1, p.JOINT_FIXED, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], pos, childFrameOrientation=quat,
                physicsClientId=self.client,
            )
            p.changeConstraint(constraint, pos, quat, maxForce=CONSTRAINT_FORCE_N, physicsClientId=self.client)
            touched = self._move(hand, constraint, pre, grasp, abort_on_contact=True)
            self._command_fingers(hand, 0.0)
            self._step(round(CLOSE_S / SIM_DT_S))
            closed = self._opening(hand)
            if closed <= SUCCESS_MIN_OPENING_FRACTION * MAX_FINGER_WIDTH_M and self._held(hand, objects) is None:
                return HandOutcome(False, "nothing_grasped", "grasp",
                                   f"the fingers closed on nothing (opening {closed * 100:.1f} cm)",
                                   opening_m=closed, contact_on_approach=touched, steps=self._steps)
            now = grasp.copy()
            now[:3, 3] = np.asarray(p.getBasePositionAndOrientation(hand, physicsClientId=self.client)[0]) + (
                grasp[:3, 2] * HAND_TCP_OFFSET_M
            )
            self._move(hand, constraint, now, retreat_pose(now), abort_on_contact=False)
            opening = self._opening(hand)
            held = self._held(hand, objects)
            if held is not None and opening > SUCCESS_MIN_OPENING_FRACTION * MAX_FINGER_WIDTH_M:
                return HandOutcome(True, None, None, "lifted and held", held_body=held, opening_m=opening,
                                   contact_on_approach=touched, steps=self._steps)
            why = "no object between the fingers" if held is None else f"opening {opening * 100:.1f} cm"
            return HandOutcome(False, "dropped_on_retreat", "retreat", f"lost the object on the retreat ({why})",
                               opening_m=opening, contact_on_approach=touched, steps=self._steps)
        finally:
            if constraint >= 0:
                p.removeConstraint(constraint, physicsClientId=self.client)
            p.removeBody(hand, physicsClientId=self.client)


def execute_floating(world: SimWorld, grasp_pose: npt.ArrayLike, objects: Collection[int] | None = None) -> tuple[HandOutcome, int | None]:
    """One free-hand grasp in a :class:`~sim.world.SimWorld` (physics advanced with ``world.step``, so
    its sim clock moves on). ``objects``: the project object ids that count (default: all). Returns the
    outcome and the project object id held (None unless success). The world must not be used from
    another thread meanwhile (the hand's pybullet calls run on the caller's thread)."""
    ids = range(len(world.objects)) if objects is None else objects
    body_to_object = {world.body_id(i): i for i in ids}
    hand = FloatingHand(world.client, world.step)
    out = hand.execute(grasp_pose, body_to_object)
    return out, (body_to_object[out.held_body] if out.held_body is not None else None)


# ---------------------------------------------------------------------------------------- scene upkeep
PARK_ORIGIN = (20.0, 20.0, 5.0)
"""Where removed objects go: far behind the camera, out of every view and reach."""
PARK_SPACING_M = 1.0


def remove_object(world: SimWorld, object_id: int) -> None:
    """Take an object out of the scene for good (the protocol removes every grasped object): parked far
    out of view, static, colliding with nothing. Its id stays valid (``world.objects`` keeps it)."""
    client, body = world.client, world.body_id(object_id)
    pos = (PARK_ORIGIN[0] + PARK_SPACING_M * object_id, PARK_ORIGIN[1], PARK_ORIGIN[2])
    p.resetBasePositionAndOrientation(body, pos, (0.0, 0.0, 0.0, 1.0), physicsClientId=client)
    p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=client)
    for link in range(-1, p.getNumJoints(body, physicsClientId=client)):
        p.changeDynamics(body, link, mass=0.0, physicsClientId=client)
        p.setCollisionFilterGroupMask(body, link, 0, 0, physicsClientId=client)


def is_removed(world: SimWorld, object_id: int) -> bool:
    """Whether :func:`remove_object` parked this object."""
    pos, _ = p.getBasePositionAndOrientation(world.body_id(object_id), physicsClientId=world.client)
    return bool(pos[0] >= PARK_ORIGIN[0] - 1.0 and pos[2] >= PARK_ORIGIN[2] - 1.0)


def wait_for_rest(world: SimWorld, object_ids: Collection[int], max_steps: int) -> int:
    """Step the world until the objects are at rest (checked every REST_CHECK_EVERY steps) or
    ``max_steps``; returns the steps run."""
    bodies = [world.body_id(i) for i in object_ids]
    steps = 0
    while steps < max_steps:
        n = min(REST_CHECK_EVERY, max_steps - steps)
        world.step(n)
        steps += n
        moving = False
        for b in bodies:
            lin, ang = p.getBaseVelocity(b, physicsClientId=world.client)
            if np.linalg.norm(lin) > REST_LINEAR_TOL or np.linalg.norm(ang) > REST_ANGULAR_TOL:
                moving = True
                break
        if not moving:
            break
    return steps


def objects_outside_workspace(world: SimWorld, object_ids: Collection[int]) -> list[int]:
    """The objects (of ``object_ids``) that left the protocol's workspace (``sim.scene.in_clutter_workspace``:
    off the 30 cm square, e.g. pushed away, dropped in the tray, or off the table)."""
    out = []
    for i in object_ids:
        lo, hi = world.object_aabb(i)
        if not in_clutter_workspace(lo, hi):
            out.append(i)
    return out


class FreeHandCell:
    """A sim world as the free hand's planners see it: the world's camera, fixtures, regions and table,
    and no arm, so every pose is reachable (the protocol's hand has no kinematics to respect).

    A :class:`core.cell.WorkCell` for planning only: the free hand executes a grasp itself
    (:func:`execute_floating`), so :meth:`execute` refuses. Closing the cell closes the world.
    """

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    @property
    def table_height(self) -> float:
        return self.world.table_height

    def capture(self) -> RGBDFrame:
        return self.world.capture()

    def fixture_boxes(self) -> tuple[Box, ...]:
        return self.world.fixture_boxes()

    def fixtures(self) -> tuple[Fixture, ...]:
        return self.world.fixtures()

    def describe_arm(self) -> ArmDescription:
        return self.world.describe_arm()

    def named_regions(self) -> dict[str, Box]:
        return self.world.named_regions()

    def reachability_check(self, pose: npt.ArrayLike) -> tuple[bool, str]:
        return True, "free-floating hand: no arm"

    def place_position(self) -> FloatArray:
        return self.world.place_position()

    def joint_names(self) -> list[str]:
        return self.world.joint_names()

    def joint_positions(self) -> FloatArray:
        return self.world.joint_positions()

    def robot_description(self) -> Path:
        return self.world.robot_description()

    def execute(self, plan: PickPlan, target: PickTarget, motion: PickMotion, **_: object) -> PickOutcome:
        raise RuntimeError("the free hand executes grasps itself (sim.floating_hand.execute_floating); this cell only plans")

    def close(self) -> None:
        self.world.close()
