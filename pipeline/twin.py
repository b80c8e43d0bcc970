"""The twin: a planned pick motion played in a pybullet copy of the arm before the real arm moves.

:class:`TwinCheck` holds its own pybullet client (``p.connect(p.DIRECT)``), never the sim world the
pick is made in: a check poses the twin's arm kinematically, and doing that in the world being picked
from would move the real (simulated) arm. The twin holds the arm's URDF at ``ArmDescription.base_pose``
with a fixed base, the cell's fixtures (table, tray floor and walls) as boxes, and the observed scene
(the camera's points without the target) as collision geometry. :meth:`TwinCheck.check` plays a
:class:`core.trajectory.PickMotion` and answers a :class:`TwinVerdict`: clear, or the first problem in
time order in operator words ("the hand would hit the tray wall 0.42 s into the carry").

Rules, and why:

- One client per :class:`TwinCheck`, reused across checks: loading the URDF costs more than a whole
  check. The obstacle bodies are replaced when the scene differs from the last check's and kept when
  it is the same (several motions are often checked against one frame). pybullet keeps the shapes
  of removed bodies until its world is reset, so every ``REBUILDS_BEFORE_RESET`` bodies the client is
  emptied and the arm loaded again: a long-running twin must not grow without end.
- Joints are mapped by name from the trajectory to the URDF: a trajectory names its joints, and the
  URDF's joint order is no promise. Unknown joint names, segments that name different joints, a
  ``start`` shorter than the joint list or segment indices out of range are malformed input and raise
  ``ValueError``; a bad motion never raises, it is refused.
- Obstacles: each :class:`core.cell.Fixture` is a box. The obstacle points are voxelised at
  ``TwinScene.voxel_m`` into one static body of boxes (voxels merged into larger boxes that cover
  exactly them), solid, so that a link that steps inside an object between two samples still touches
  it. Not a triangle mesh: pybullet's ``createCollisionShape`` keeps a reference to the vertex and
  index lists it is given, so each mesh built from a new scene would stay in memory for good; nor
  ``createCollisionShapeArray`` alone: it keeps 16 shapes and drops the rest without a word, and
  ``createMultiBody`` keeps 128 links, so the boxes go 16 to a link (and into a second body only past
  2048 boxes). Voxels within one voxel of a target point's voxel are dropped: mixed depth pixels at
  the target's rim leave its skin in the scene cloud, and the hand must be free to touch the target.
  Voxels within one voxel of a fixture are dropped too: they are the table top or the tray the camera
  saw, which the twin holds as exact boxes; as points they would make the arm's base and every grasp
  close to the table collide with their own noise. Below a seen voxel, down to the table, is taken
  as solid (the camera sees objects' tops and near sides, and objects stand on the table): a link
  cannot pass through a one-voxel shell between two checked samples.
- Sampling: each segment is checked at samples spaced so that no joint moves more than
  ``max_step_rad`` between two checked samples, however they are timed: a collision depends on where
  the arm goes, not on how fast. The joint limits are checked at every sample of the trajectory and
  at finer samples between them, where the segment's cubic interpolation (``JointTrajectory.sample``,
  what a controller follows) could overshoot.
- Contacts: every arm link with collision geometry against every obstacle body. One collision
  detection pass per sample finds the candidate pairs; each is confirmed with ``getClosestPoints``, so
  that a contact point kept from an earlier pose is never reported. ``clearance_m`` grows the fixtures
  and the voxel boxes by that much, so coming closer than it to an obstacle is a contact. The arm's
  base does not move and is not checked against the scene (it stands on the table). Self-collision:
  the link pairs that are neither adjacent (parent and child, across links without geometry) nor
  already touching at the URDF's zero pose or the arm's home pose, fingers open or closed (such pairs
  touch by construction, as the two fingers do when closed), computed once per twin.
- Fingers: the joints of the URDF outside the planning group (the Panda's two finger joints) are set
  to half the opening each, ``gripper_width_m`` or the arm's widest. While they hold the object
  (after segment ``motion.close_after`` until ``motion.open_after``) they are at the motion's
  ``held_width_m`` (when it says) and are checked against the fixtures only: closed on the object,
  they are inside the space it takes and may brush the neighbours it rises past. On a guarded segment
  (the approach's last line) the fingers' first contact with the scene is where the move would stop:
  within ``GUARDED_STOP_MAX_M`` of the grasp the fingers close there, further short it is refused.
  The held object is a box attached to the gripper (the target's points at the grasp, in the gripper
  frame, their 5th to 95th percentiles less a few millimetres of depth noise), checked against the
  fixtures and the scene from the carry on; not on the lift, which raises it straight off the table
  and its neighbours, where it touches them by definition.
- Start and joins: the first sample must be ``start`` (the arm's current joints) within 1e-3 rad and
  each segment must begin where the one before ends, within 1e-3 rad; otherwise ``bad_start``: a
  controller would jump.
- Reach: the gripper frame (``ArmDescription.gripper_frame``) at the end of segment
  ``motion.close_after`` must be within 5 mm and 2 degrees of ``motion.grasp_pose``, else ``reach``:
  the fingers would close somewhere else than the grasp was planned.
- The verdict names the first problem in time order; at one sample a joint limit comes before a
  contact with an obstacle, which comes before a self-collision.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from types import TracebackType
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
import pybullet as p

from core.arm import ArmDescription, joint_limits_violation
from core.cell import Fixture
from core.geometry import matrix_to_quat_xyzw, quat_xyzw_to_matrix
from core.grasp import PickPhase
from core.trajectory import JointTrajectory, PickMotion

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

TwinVerdictKind = Literal["clear", "collision", "self_collision", "joint_limit", "reach", "bad_start"]
"""What the check found: nothing; an arm link touching the scene or a fixture; two arm links touching;
a joint outside its limits; the gripper not getting to the grasp pose; a motion that does not start
where the arm is or whose segments do not join."""
TWIN_VERDICT_KINDS: tuple[TwinVerdictKind, ...] = get_args(TwinVerdictKind)

JOIN_TOLERANCE_RAD = 1e-3
REACH_POSITION_TOLERANCE_M = 0.005
REACH_ORIENTATION_TOLERANCE_RAD = float(np.deg2rad(2.0))
LIMIT_TOLERANCE_RAD = 1e-6
"""The tolerance of ``core.arm.joint_limits_violation``."""

SCENE_OBJECT_WORDS = "an object in the scene"
MAX_COMPOUND_SHAPES = 16
"""pybullet keeps only the first 16 shapes given to ``createCollisionShapeArray`` (silently)."""
MAX_BODY_LINKS = 127
"""pybullet keeps only the first 128 links (base included) given to ``createMultiBody`` (silently)."""
GUARDED_STOP_MAX_M = 0.015
"""A guarded approach whose fingers first touch the scene this close to the grasp closes there; further
short, the pick would miss the target or push a neighbour, and is refused."""
HELD_SHRINK_M = 0.003
"""The held object's box is this much smaller each side than its points' extent: depth noise widens it."""
REBUILDS_BEFORE_RESET = 200
"""Obstacle bodies built before the twin empties its client and loads the arm again (see ``_reset_world``)."""

# Words for the Panda's links (URDF link name -> what an operator calls it).
_PANDA_LINK_WORDS: dict[str, str] = {
    "panda_link0": "the arm's base",
    "panda_link1": "the shoulder",
    "panda_link2": "the upper arm",
    "panda_link3": "the upper arm",
    "panda_link4": "the elbow",
    "panda_link5": "the forearm",
    "panda_link6": "the wrist",
    "panda_link7": "the wrist",
    "panda_link8": "the wrist",
    "panda_hand": "the hand",
}


def link_words(link_name: str) -> str:
    """A URDF link's name in operator words ("the hand", "a finger", "the forearm")."""
    if link_name in _PANDA_LINK_WORDS:
        return _PANDA_LINK_WORDS[link_name]
    low = link_name.lower()
    if "finger" in low:
        return "a finger"
    if "hand" in low or "gripper" in low:
        return "the hand"
    if "base" in low:
        return "the arm's base"
    return "the arm's " + link_name.replace("_", " ")


def fixture_words(fixture: Fixture) -> str:
    """A fixture in operator words: "the table", "the tray wall", "the tray floor"."""
    name = fixture.name.lower()
    if fixture.kind == "tray":
        if "wall" in name:
            return "the tray wall"
        if "floor" in name:
            return "the tray floor"
        return "the tray"
    return "the table"


@dataclass(frozen=True)
class TwinScene:
    """What the twin holds besides the arm, all in the world frame (m).

    fixtures: the table, the tray floor and walls. obstacle_points: (N, 3) the observed scene without
    the target. target_points: (M, 3) the target's own points, which the hand may touch (obstacle
    voxels next to them are dropped). voxel_m: the edge of the obstacle voxels.
    """

    fixtures: tuple[Fixture, ...]
    obstacle_points: FloatArray
    target_points: FloatArray
    voxel_m: float = 0.01

    def __post_init__(self) -> None:
        for name in ("obstacle_points", "target_points"):
            value = np.asarray(getattr(self, name), dtype=np.float64)
            if value.size == 0:
                value = np.zeros((0, 3))
            if value.ndim != 2 or value.shape[1] != 3:
                raise ValueError(f"{name} must be N x 3, got {value.shape}")
            object.__setattr__(self, name, value)
        if not (np.isfinite(self.voxel_m) and self.voxel_m > 0.0):
            raise ValueError(f"voxel_m must be positive, got {self.voxel_m}")
        object.__setattr__(self, "fixtures", tuple(self.fixtures))
        if len(self.fixtures) > MAX_BODY_LINKS + 1:
            raise ValueError(f"at most {MAX_BODY_LINKS + 1} fixtures, got {len(self.fixtures)}")


@dataclass(frozen=True)
class TwinVerdict:
    """The answer of a check: ok only for kind "clear".

    reason: in operator words. segment: index into ``motion.segments`` of the problem, phase its
    phase, time_s the time into that segment (None when clear). check_ms: how long the check took.
    """

    ok: bool
    kind: TwinVerdictKind
    reason: str
    segment: int | None
    phase: PickPhase | None
    time_s: float | None
    check_ms: float


@dataclass(frozen=True)
class _Problem:
    kind: TwinVerdictKind
    reason: str
    segment: int
    phase: PickPhase
    time_s: float


@dataclass(frozen=True)
class _Obstacle:
    body: int
    words: tuple[str, ...]
    """Per link index + 1 (the base is link -1): what the operator calls what the arm touched."""
    table_links: frozenset[int]
    """Links of this body that are a table: the arm's base may touch them."""


def hermite_positions(trajectory: JointTrajectory, times: FloatArray) -> FloatArray:
    """Positions at ``times`` as ``JointTrajectory.sample`` interpolates them, for many times at once."""
    knots = trajectory.times_s
    q = trajectory.positions
    if knots.size == 1:
        return np.repeat(q[:1], times.size, axis=0)
    t = np.clip(times, 0.0, knots[-1])
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
    h = (knots[k + 1] - knots[k])[:, None]
    s = ((t - knots[k])[:, None]) / h
    q0, q1 = q[k], q[k + 1]
    v0, v1 = trajectory.velocities[k] * h, trajectory.velocities[k + 1] * h
    s2, s3 = s * s, s * s * s
    return (2 * s3 - 3 * s2 + 1) * q0 + (s3 - 2 * s2 + s) * v0 + (-2 * s3 + 3 * s2) * q1 + (s3 - s2) * v1


def fine_samples(trajectory: JointTrajectory, max_step_rad: float) -> tuple[FloatArray, FloatArray]:
    """Every sample of ``trajectory`` plus interpolated ones between them, so that no joint moves more
    than ``max_step_rad`` between neighbours: (times, positions)."""
    times = trajectory.times_s.copy()
    q = trajectory.positions.copy()
    for _ in range(8):
        if times.size < 2:
            break
        step = np.abs(np.diff(q, axis=0)).max(axis=1)
        parts = np.ceil(step / max_step_rad).astype(np.int64)
        if np.all(parts <= 1):
            break
        parts = np.maximum(parts, 1)
        starts = np.repeat(times[:-1], parts)
        widths = np.repeat(np.diff(times) / parts, parts)
        offsets = np.arange(int(parts.sum())) - np.repeat(np.cumsum(parts) - parts, parts)
        times = np.append(starts + widths * offsets, times[-1])
        q = hermite_positions(trajectory, times)
        q[0], q[-1] = trajectory.positions[0], trajectory.positions[-1]
    return times, q


def checked_indices(q: FloatArray, max_step_rad: float) -> IntArray:
    """Indices into ``q`` (fine samples) to check, first and last included, spaced so that the joints'
    largest movement summed along the way is at most ``max_step_rad`` between two of them (so no joint
    moves more than that between checked samples)."""
    n = q.shape[0]
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    arc = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(q, axis=0)).max(axis=1))])
    keep = [0]
    while keep[-1] < n - 1:
        i = keep[-1]
        j = int(np.searchsorted(arc, arc[i] + max_step_rad + 1e-12, side="right")) - 1
        keep.append(min(max(j, i + 1), n - 1))
    return np.asarray(keep, dtype=np.int64)


def _rotation_angle(a: FloatArray, b: FloatArray) -> float:
    c = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))


class TwinCheck:
    """A pybullet twin of one arm that checks pick motions before the arm runs them.

    Calls are serialised by a lock. Close it (or use it as a context manager) to free its client.
    """

    def __init__(self, arm: ArmDescription, *, max_step_rad: float = 0.03, clearance_m: float = 0.0) -> None:
        if not (np.isfinite(max_step_rad) and max_step_rad > 0.0):
            raise ValueError(f"max_step_rad must be positive, got {max_step_rad}")
        if not (np.isfinite(clearance_m) and clearance_m >= 0.0):
            raise ValueError(f"clearance_m must be >= 0, got {clearance_m}")
        self.arm = arm
        self.max_step_rad = float(max_step_rad)
        self.clearance_m = float(clearance_m)
        self._lock = threading.Lock()
        self._fixtures: _Obstacle | None = None
        self._fixtures_key: tuple[tuple[Fixture, ...], float] | None = None
        self._voxels: tuple[_Obstacle, ...] = ()
        self._voxels_key: tuple[float, float, bytes] | None = None
        self._bodies_built = 0
        self._client: int | None = p.connect(p.DIRECT)
        try:
            self._robot = self._load_robot()
            self._read_arm()
            self._self_pairs = self._find_self_pairs()
            self._filter_self_pairs()
        except BaseException:
            self.close()
            raise

    # ------------------------------------------------------------------------------------ set-up
    @property
    def client(self) -> int:
        """The twin's own pybullet client."""
        if self._client is None:
            raise RuntimeError("the twin is closed")
        return self._client

    def _load_robot(self) -> int:
        pose = np.asarray(self.arm.base_pose, dtype=np.float64)
        return p.loadURDF(
            str(self.arm.urdf),
            pose[:3, 3].tolist(),
            matrix_to_quat_xyzw(pose[:3, :3]).tolist(),
            useFixedBase=True,
            flags=p.URDF_USE_SELF_COLLISION,
            physicsClientId=self.client,
        )

    def _read_arm(self) -> None:
        """Joints by name, their limits, the links with collision geometry, the gripper's joints."""
        c, robot = self.client, self._robot
        count = p.getNumJoints(robot, physicsClientId=c)
        infos = [p.getJointInfo(robot, j, physicsClientId=c) for j in range(count)]
        self._joint_index: dict[str, int] = {}
        self._lower: dict[int, float] = {}
        self._upper: dict[int, float] = {}
        self._link_names: dict[int, str] = {-1: p.getBodyInfo(robot, physicsClientId=c)[0].decode()}
        self._parent: dict[int, int] = {}
        for j, info in enumerate(infos):
            self._link_names[j] = info[12].decode()
            self._parent[j] = int(info[16])
            if info[2] in (p.JOINT_REVOLUTE, p.JOINT_PRISMATIC):
                self._joint_index[info[1].decode()] = j
                lo, hi = float(info[8]), float(info[9])
                self._lower[j], self._upper[j] = (lo, hi) if lo <= hi else (-np.inf, np.inf)  # continuous
        by_link = {name: j for j, name in self._link_names.items()}
        if self.arm.gripper_frame not in by_link:
            raise ValueError(f"the URDF has no link {self.arm.gripper_frame!r} (the gripper frame)")
        self._gripper_link = by_link[self.arm.gripper_frame]
        missing = [n for n in self.arm.joint_names if n not in self._joint_index]
        if missing:
            raise ValueError(f"the URDF has no movable joints {missing}")
        self._collision_links = tuple(
            j for j in range(-1, count) if p.getCollisionShapeData(robot, j, physicsClientId=c)
        )
        # The gripper: the movable joints outside the planning group (the Panda's two fingers).
        self._gripper_joints = tuple(j for n, j in self._joint_index.items() if n not in self.arm.joint_names)
        # The links the gripper's joints move: the fingers, which a guarded approach may stop on.
        self._finger_links = frozenset(self._gripper_joints)

    def _find_self_pairs(self) -> frozenset[tuple[int, int]]:
        """Link pairs checked for self-collision: not adjacent, not touching at the zero or home pose."""
        c, robot = self.client, self._robot
        links = self._collision_links
        with_shape = set(links)

        def parent(j: int) -> int | None:
            return self._parent[j] if j >= 0 else None

        def collision_parent(j: int) -> int | None:
            k = parent(j)
            while k is not None and k not in with_shape:
                k = parent(k)
            return k

        ignore: set[tuple[int, int]] = set()
        for j in links:
            for k in (parent(j), collision_parent(j)):
                if k is not None:
                    ignore.add((min(j, k), max(j, k)))
        home = {self._joint_index[n]: v for n, v in zip(self.arm.joint_names, self.arm.home, strict=False)}
        movable = sorted(self._joint_index.values())
        open_each = self.arm.gripper_max_opening_m / 2.0
        poses = (
            dict.fromkeys(movable, 0.0),
            {j: home.get(j, open_each) for j in movable},
            {j: home.get(j, 0.0) for j in movable},
        )
        pairs = [(a, b) for i, a in enumerate(links) for b in links[i + 1 :] if (a, b) not in ignore]
        for pose in poses:
            for j, v in pose.items():
                p.resetJointState(robot, j, float(np.clip(v, self._lower[j], self._upper[j])), 0.0, physicsClientId=c)
            for a, b in pairs:
                if p.getClosestPoints(robot, robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=c):
                    ignore.add((a, b))
        return frozenset(pair for pair in pairs if pair not in ignore)

    def _filter_self_pairs(self) -> None:
        """Let the collision detection pair only the self-collision pairs that are checked."""
        links = self._collision_links
        for i, a in enumerate(links):
            for b in links[i + 1 :]:
                if (a, b) not in self._self_pairs:
                    p.setCollisionFilterPair(self._robot, self._robot, a, b, 0, physicsClientId=self.client)

    def _reset_world(self) -> None:
        """Empty the client and load the arm again: pybullet keeps the collision shapes of removed
        bodies, so a twin that rebuilt its scene without end would grow without end."""
        p.resetSimulation(physicsClientId=self.client)
        self._robot = self._load_robot()
        self._filter_self_pairs()
        self._fixtures, self._voxels = None, ()
        self._fixtures_key = self._voxels_key = None
        self._bodies_built = 0

    def close(self) -> None:
        """Disconnect the twin's client (idempotent)."""
        if self._client is not None:
            try:
                p.disconnect(physicsClientId=self._client)
            finally:
                self._client = None

    def __enter__(self) -> TwinCheck:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # ------------------------------------------------------------------------------------ scene
    def _set_scene(self, scene: TwinScene) -> None:
        """Replace the obstacle bodies that differ from the last check's."""
        fixtures_key = (scene.fixtures, self.clearance_m)
        cells = obstacle_voxels(scene)
        voxels_key = (scene.voxel_m, self.clearance_m, cells.tobytes())
        fixtures_new, voxels_new = fixtures_key != self._fixtures_key, voxels_key != self._voxels_key
        if not (fixtures_new or voxels_new):
            return
        if self._bodies_built >= REBUILDS_BEFORE_RESET:
            self._reset_world()
            fixtures_new = voxels_new = True
        c, grow = self.client, self.clearance_m
        if fixtures_new:
            if self._fixtures is not None:
                p.removeBody(self._fixtures.body, physicsClientId=c)
            self._fixtures = None
            if scene.fixtures:
                lo = np.array([f.lo for f in scene.fixtures], dtype=np.float64)
                hi = np.array([f.hi for f in scene.fixtures], dtype=np.float64)
                words = tuple(fixture_words(f) for f in scene.fixtures)
                table = frozenset(i - 1 for i, f in enumerate(scene.fixtures) if f.kind == "table")
                self._fixtures = self._box_bodies(lo - grow, hi + grow, 1, words, table)[0]
                self._bodies_built += 1
            self._fixtures_key = fixtures_key
        if voxels_new:
            for obstacle in self._voxels:
                p.removeBody(obstacle.body, physicsClientId=c)
            self._voxels = ()
            if cells.shape[0]:
                lo, hi = voxel_boxes(cells)
                v = scene.voxel_m
                lo_m = lo.astype(np.float64) * v - grow
                hi_m = (hi + 1).astype(np.float64) * v + grow
                self._voxels = self._box_bodies(lo_m, hi_m, MAX_COMPOUND_SHAPES, (SCENE_OBJECT_WORDS,), frozenset())
                self._bodies_built += len(self._voxels)
            self._voxels_key = voxels_key

    def _box_bodies(
        self, lo: FloatArray, hi: FloatArray, per_link: int, words: tuple[str, ...], table: frozenset[int]
    ) -> tuple[_Obstacle, ...]:
        """Static bodies of the world boxes (lo, hi) (B, 3): ``per_link`` boxes to a link (one
        compound shape), in as few bodies as pybullet's limit of links to a body allows."""
        c = self.client
        centers = (lo + hi) / 2.0
        halves = np.maximum((hi - lo) / 2.0, 1e-4)
        shapes = []
        for k in range(0, lo.shape[0], per_link):
            n = min(per_link, lo.shape[0] - k)
            shapes.append(
                p.createCollisionShapeArray(
                    [p.GEOM_BOX] * n,
                    halfExtents=halves[k : k + n].tolist(),
                    collisionFramePositions=centers[k : k + n].tolist(),
                    physicsClientId=c,
                )
            )
        bodies: list[_Obstacle] = []
        for k in range(0, len(shapes), MAX_BODY_LINKS + 1):
            group = shapes[k : k + MAX_BODY_LINKS + 1]
            n = len(group) - 1
            body = p.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=group[0],
                basePosition=[0.0, 0.0, 0.0],
                linkMasses=[0.0] * n,
                linkCollisionShapeIndices=group[1:],
                linkVisualShapeIndices=[-1] * n,
                linkPositions=[[0.0, 0.0, 0.0]] * n,
                linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
                linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n,
                linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n,
                linkParentIndices=[0] * n,
                linkJointTypes=[p.JOINT_FIXED] * n,
                linkJointAxis=[[0.0, 0.0, 1.0]] * n,
                physicsClientId=c,
            )
            bodies.append(_Obstacle(body, words, table))
        return tuple(bodies)

    # ------------------------------------------------------------------------------------ check
    def check(
        self, motion: PickMotion, scene: TwinScene, start: npt.ArrayLike, *, gripper_width_m: float | None = None
    ) -> TwinVerdict:
        """Play ``motion`` from ``start`` in the twin holding ``scene``: the first problem in time order.

        start: the arm's joints now, in the order of ``motion.joint_names`` (extra trailing values,
        such as the fingers an arm reports after its planning group, are ignored). gripper_width_m:
        the fingers' opening (default: the arm's widest), kept while they hold the object. Raises
        ``ValueError`` for malformed input only (unknown joints, shapes, indices out of range)."""
        t0 = time.perf_counter()
        with self._lock:
            joints, q_start = self._validate(motion, start)
            width = self.arm.gripper_max_opening_m if gripper_width_m is None else float(gripper_width_m)
            if not (np.isfinite(width) and width >= 0.0):
                raise ValueError(f"gripper_width_m must be >= 0, got {gripper_width_m}")
            self._set_scene(scene)
            held = self._held_body(motion, scene)
            try:
                problem = self._play(motion, joints, q_start, width, held)
            finally:
                if held is not None:
                    p.removeBody(held[0], physicsClientId=self.client)
        ms = (time.perf_counter() - t0) * 1e3
        if problem is None:
            return TwinVerdict(True, "clear", "clear", None, None, None, ms)
        return TwinVerdict(False, problem.kind, problem.reason, problem.segment, problem.phase, problem.time_s, ms)

    def _validate(self, motion: PickMotion, start: npt.ArrayLike) -> tuple[list[int], FloatArray]:
        if not motion.segments:
            raise ValueError("a motion needs at least one segment")
        names = motion.joint_names
        for i, segment in enumerate(motion.segments):
            if segment.trajectory.joint_names != names:
                raise ValueError(f"segment {i} names joints {segment.trajectory.joint_names}, segment 0 {names}")
        unknown = [n for n in names if n not in self._joint_index]
        if unknown:
            raise ValueError(f"the arm's URDF has no movable joints {unknown}")
        if len(set(names)) != len(names):
            raise ValueError(f"joint names repeat: {names}")
        q = np.asarray(start, dtype=np.float64).reshape(-1)
        if q.size < len(names) or not np.isfinite(q[: len(names)]).all():
            raise ValueError(f"start must hold {len(names)} finite joint positions, got {q.size} values")
        n = len(motion.segments)
        if not (0 <= motion.close_after < n and 0 <= motion.open_after < n):
            raise ValueError(f"close_after and open_after must index the {n} segments")
        if np.asarray(motion.grasp_pose).shape != (4, 4):
            raise ValueError("grasp_pose must be 4 x 4")
        return [self._joint_index[name] for name in names], q[: len(names)]

    def _held_body(self, motion: PickMotion, scene: TwinScene) -> tuple[int, FloatArray] | None:
        """The held object as a box in the gripper frame at the grasp (the target's points, their
        5th to 95th percentiles, so a stray depth pixel does not grow it): (body, its centre in the
        gripper frame). None without target points."""
        points = scene.target_points
        if points.shape[0] < 10:
            return None
        grasp = np.asarray(motion.grasp_pose, dtype=np.float64)
        local = (points - grasp[:3, 3]) @ grasp[:3, :3]
        lo, hi = np.percentile(local, 5, axis=0), np.percentile(local, 95, axis=0)
        half = np.maximum((hi - lo) / 2.0 - HELD_SHRINK_M, 0.002)
        c = self.client
        shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=c)
        body = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=shape, physicsClientId=c)
        self._bodies_built += 1
        return body, (lo + hi) / 2.0

    def _held_contact(self, held: tuple[int, FloatArray]) -> str | None:
        """Pose the held box at the gripper and say what it would touch, or None."""
        c, robot = self.client, self._robot
        body, centre = held
        state = p.getLinkState(robot, self._gripper_link, computeForwardKinematics=True, physicsClientId=c)
        rotation = quat_xyzw_to_matrix(np.asarray(state[5], dtype=np.float64))
        position = np.asarray(state[4], dtype=np.float64) + rotation @ centre
        p.resetBasePositionAndOrientation(body, position.tolist(), list(state[5]), physicsClientId=c)
        for obstacle in (self._fixtures, *self._voxels):
            if obstacle is None:
                continue
            points = p.getClosestPoints(body, obstacle.body, 0.0, physicsClientId=c)
            if points:
                other = int(points[0][4])
                return f"the object in the hand would hit {obstacle.words[min(other + 1, len(obstacle.words) - 1)]}"
        return None

    def _play(
        self, motion: PickMotion, joints: list[int], q_start: FloatArray, width: float,
        held: tuple[int, FloatArray] | None = None,
    ) -> _Problem | None:
        c, robot = self.client, self._robot
        names = motion.joint_names
        lower = np.array([self._lower[j] for j in joints])
        upper = np.array([self._upper[j] for j in joints])
        # Joints the motion does not drive: the gripper's are at the opening, the arm's stay at home.
        for j in self._gripper_joints:
            if j not in joints:
                each = float(np.clip(width / 2.0, self._lower[j], self._upper[j]))
                p.resetJointState(robot, j, each, 0.0, physicsClientId=c)
        for name, value in zip(self.arm.joint_names, self.arm.home, strict=False):
            j = self._joint_index[name]
            if j not in joints:
                p.resetJointState(
                    robot, j, float(np.clip(value, self._lower[j], self._upper[j])), 0.0, physicsClientId=c
                )
        # The held object is checked from the carry on: on the lift it rises straight off its own
        # resting place, where it touches the table and its neighbours by definition.
        carrying = {
            i for i in range(motion.close_after + 1, motion.open_after + 1) if motion.segments[i].phase != "lift"
        }
        previous_end = q_start
        holding = set(range(motion.close_after + 1, motion.open_after + 1))
        for i, segment in enumerate(motion.segments):
            traj = segment.trajectory
            during = f"the {segment.phase}"
            held_width = motion.held_width_m if i in holding and motion.held_width_m is not None else width
            for j in self._gripper_joints:
                if j not in joints:
                    each = float(np.clip(held_width / 2.0, self._lower[j], self._upper[j]))
                    p.resetJointState(robot, j, each, 0.0, physicsClientId=c)
            jump = np.abs(traj.positions[0] - previous_end)
            if jump.max() > JOIN_TOLERANCE_RAD:
                k = int(np.argmax(jump))
                where = "where the arm is" if i == 0 else f"where the {motion.segments[i - 1].phase} ends"
                reason = f"{during} would not start {where}: {names[k]} is {jump[k]:.3f} rad off"
                return _Problem("bad_start", reason, i, segment.phase, 0.0)
            previous_end = traj.positions[-1]

            times, q = fine_samples(traj, self.max_step_rad)
            outside = (q < lower - LIMIT_TOLERANCE_RAD) | (q > upper + LIMIT_TOLERANCE_RAD)
            bad_rows = np.flatnonzero(outside.any(axis=1))
            limit_at = int(bad_rows[0]) if bad_rows.size else q.shape[0]
            for k in checked_indices(q, self.max_step_rad):
                if k >= limit_at:
                    break
                p.resetJointStatesMultiDof(robot, joints, q[k, :, None].tolist(), physicsClientId=c)
                hit = self._contact(guarded=segment.guarded, holding=i in holding)
                if hit is not None and hit[1] == "guard":
                    # The guarded move stops at its first contact and the fingers close there: fine
                    # just short of the grasp, a miss or a push on a neighbour further up.
                    short = self._short_of_grasp(np.asarray(motion.grasp_pose, dtype=np.float64))
                    if short <= GUARDED_STOP_MAX_M:
                        break
                    t = float(times[k])
                    reason = (f"the approach would stop {short * 100:.1f} cm short of the grasp, a finger on an "
                              f"object in the scene {t:.2f} s into {during}")
                    return _Problem("collision", reason, i, segment.phase, t)
                if hit is None and held is not None and i in carrying:
                    held_hit = self._held_contact(held)
                    hit = None if held_hit is None else (held_hit, "collision")
                if hit is not None:
                    t = float(times[k])
                    kind: TwinVerdictKind = "self_collision" if hit[1] == "self_collision" else "collision"
                    return _Problem(kind, f"{hit[0]} {t:.2f} s into {during}", i, segment.phase, t)
            if limit_at < q.shape[0]:
                fine = JointTrajectory(names, times, q, np.zeros_like(q), np.zeros_like(q))
                text = (
                    joint_limits_violation(fine, lower, upper, LIMIT_TOLERANCE_RAD) or "a joint would leave its limits"
                )
                return _Problem("joint_limit", f"{text}, in {during}", i, segment.phase, float(times[limit_at]))
            if i == motion.close_after:
                miss = self._reach_miss(joints, traj.positions[-1], np.asarray(motion.grasp_pose, dtype=np.float64))
                if miss is not None:
                    reason = f"the arm would not reach the grasp: at the end of {during} the gripper would be {miss}"
                    return _Problem("reach", reason, i, segment.phase, traj.duration_s)
        return None

    def _contact(
        self, *, guarded: bool = False, holding: bool = False
    ) -> tuple[str, Literal["collision", "self_collision", "guard"]] | None:
        """What the arm touches at its present joints, in words, or None.

        One collision detection pass finds the candidate pairs (broad phase and all); each is confirmed
        with ``getClosestPoints``, so that a contact point the detection keeps from an earlier pose is
        never taken for a contact."""
        c, robot = self.client, self._robot
        p.performCollisionDetection(physicsClientId=c)
        obstacle_pairs: set[tuple[int, int, int]] = set()
        self_pairs: set[tuple[int, int]] = set()
        for point in p.getContactPoints(bodyA=robot, physicsClientId=c):
            body_a, body_b, link_a, link_b = int(point[1]), int(point[2]), int(point[3]), int(point[4])
            if float(point[8]) > 0.0:
                continue
            if body_a != robot:
                body_a, body_b, link_a, link_b = body_b, body_a, link_b, link_a
            if body_b == robot:
                self_pairs.add((min(link_a, link_b), max(link_a, link_b)))
            else:
                obstacle_pairs.add((body_b, link_a, link_b))
        if holding:
            # Closed on the object, the fingers are inside the space it takes; they may brush the
            # neighbours it rises past. The fixtures stay checked, and the object itself is.
            voxel_bodies = {o.body for o in self._voxels}
            obstacle_pairs = {(b, link, o) for b, link, o in obstacle_pairs
                              if not (b in voxel_bodies and link in self._finger_links)}
        if guarded:
            voxel_bodies = {o.body for o in self._voxels}
            touching = [(b, link) for b, link, _ in obstacle_pairs if b in voxel_bodies and link in self._finger_links]
            obstacle_pairs = {(b, link, o) for b, link, o in obstacle_pairs
                              if not (b in voxel_bodies and link in self._finger_links)}
            guard_hit = any(p.getClosestPoints(robot, b, 0.0, linkIndexA=link, physicsClientId=c) for b, link in touching)
        else:
            guard_hit = False
        deepest: tuple[float, str] | None = None
        for obstacle in (self._fixtures, *self._voxels):
            if obstacle is None:
                continue
            for body, link, other in obstacle_pairs:
                if body != obstacle.body or link not in self._collision_links:
                    continue
                if link == -1 and other in obstacle.table_links:
                    continue
                points = p.getClosestPoints(robot, body, 0.0, linkIndexA=link, linkIndexB=other, physicsClientId=c)
                if not points:
                    continue
                distance = min(float(pt[8]) for pt in points) + self.clearance_m  # the obstacles are grown by it
                if deepest is None or distance < deepest[0]:
                    who, thing = (
                        link_words(self._link_names[link]),
                        obstacle.words[min(other + 1, len(obstacle.words) - 1)],
                    )
                    if distance > 0.0:
                        text = f"{who} would come within {self.clearance_m * 100:.1f} cm of {thing}"
                    else:
                        text = f"{who} would hit {thing}"
                    deepest = (distance, text)
        if deepest is not None:
            return deepest[1], "collision"
        if guard_hit:
            return "a finger would touch an object in the scene", "guard"
        for a, b in sorted(self_pairs):
            if (a, b) not in self._self_pairs:
                continue
            if p.getClosestPoints(robot, robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=c):
                words_a, words_b = link_words(self._link_names[a]), link_words(self._link_names[b])
                if words_a == words_b:
                    return (
                        f"{words_a} would hit itself ({self._link_names[a]} on {self._link_names[b]})",
                        "self_collision",
                    )
                return f"{words_b} would hit {words_a}", "self_collision"
        return None

    def _short_of_grasp(self, grasp: FloatArray) -> float:
        """How far the gripper frame, as the arm stands now, is from the grasp along the approach."""
        state = p.getLinkState(self._robot, self._gripper_link, computeForwardKinematics=True, physicsClientId=self.client)
        return float(max(0.0, (grasp[:3, 3] - np.asarray(state[4], dtype=np.float64)) @ grasp[:3, 2]))

    def _reach_miss(self, joints: list[int], q: FloatArray, goal: FloatArray) -> str | None:
        """How far the gripper frame at joints ``q`` is from ``goal``, in words; None within tolerance."""
        c, robot = self.client, self._robot
        p.resetJointStatesMultiDof(robot, joints, q[:, None].tolist(), physicsClientId=c)
        state = p.getLinkState(robot, self._gripper_link, computeForwardKinematics=True, physicsClientId=c)
        off_m = float(np.linalg.norm(np.asarray(state[4], dtype=np.float64) - goal[:3, 3]))
        off_rad = _rotation_angle(quat_xyzw_to_matrix(state[5]), goal[:3, :3])
        if off_m <= REACH_POSITION_TOLERANCE_M and off_rad <= REACH_ORIENTATION_TOLERANCE_RAD:
            return None
        return f"{off_m * 100:.1f} cm and {np.rad2deg(off_rad):.1f} degrees from the grasp pose"


# ---------------------------------------------------------------------------------------- voxels
# A voxel (integer grid cell x, y, z) as one int64 code: 21 bits per axis, x in the high bits, so
# that sorted codes run along z within (x, y) and a neighbour is a fixed step away. Sorting and
# masking repeats is used throughout: np.unique is several times slower on these arrays.
_BITS = 21
_BIAS = 1 << (_BITS - 1)
_X_STEP, _Y_STEP = 1 << (2 * _BITS), 1 << _BITS


def _step(dx: int, dy: int, dz: int) -> int:
    return dx * _X_STEP + dy * _Y_STEP + dz


def _cube_steps(n: int) -> IntArray:
    r = range(-n, n + 1)
    return np.array([_step(dx, dy, dz) for dx in r for dy in r for dz in r], dtype=np.int64)


def _unique_sorted(codes: IntArray) -> IntArray:
    codes = np.sort(codes)
    return codes[np.concatenate(([True], codes[1:] != codes[:-1]))] if codes.size > 1 else codes


def _isin_sorted(codes: IntArray, sorted_set: IntArray) -> npt.NDArray[np.bool_]:
    if sorted_set.size == 0:
        return np.zeros(codes.shape, dtype=bool)
    at = np.minimum(np.searchsorted(sorted_set, codes), sorted_set.size - 1)
    return sorted_set[at] == codes


def cell_codes(cells: IntArray) -> IntArray:
    """Integer grid cells (K, 3) as codes."""
    return (cells[:, 0] + _BIAS) * _X_STEP + (cells[:, 1] + _BIAS) * _Y_STEP + (cells[:, 2] + _BIAS)


def code_cells(codes: IntArray) -> IntArray:
    """Codes back to integer grid cells (K, 3)."""
    x, rest = np.divmod(codes, _X_STEP)
    y, z = np.divmod(rest, _Y_STEP)
    return np.stack([x, y, z], axis=1) - _BIAS


def voxel_codes(points: FloatArray, voxel_m: float) -> IntArray:
    """The sorted, unique codes of the voxels that ``points`` (N, 3) fall in; non-finite points and
    points beyond the grid (10 km at 1 cm voxels) are left out."""
    cells = np.floor(points / voxel_m)
    size = np.abs(cells[:, 0]) + np.abs(cells[:, 1]) + np.abs(cells[:, 2])  # NaN for non-finite points
    return _unique_sorted(cell_codes(cells[size < _BIAS - 1].astype(np.int64)))


def obstacle_voxels(scene: TwinScene) -> IntArray:
    """The occupied obstacle voxels as integer grid cells (K, 3), sorted by x, y, z: the obstacle
    points' voxels less those within one voxel of a target point's voxel or of a fixture, each column
    then filled down to the table (:func:`fill_below`)."""
    v = scene.voxel_m
    codes = voxel_codes(scene.obstacle_points, v)
    if codes.size and scene.target_points.shape[0]:
        near = _unique_sorted((voxel_codes(scene.target_points, v)[:, None] + _cube_steps(1)[None, :]).reshape(-1))
        codes = codes[~_isin_sorted(codes, near)]
    cells = code_cells(codes)
    if scene.fixtures and cells.shape[0]:
        centers = (cells + 0.5) * v
        inside = np.zeros(cells.shape[0], dtype=bool)
        for fixture in scene.fixtures:
            lo = np.asarray(fixture.lo, dtype=np.float64) - v
            hi = np.asarray(fixture.hi, dtype=np.float64) + v
            inside |= (
                (centers[:, 0] >= lo[0])
                & (centers[:, 0] <= hi[0])
                & (centers[:, 1] >= lo[1])
                & (centers[:, 1] <= hi[1])
                & (centers[:, 2] >= lo[2])
                & (centers[:, 2] <= hi[2])
            )
        cells = cells[~inside]
    tables = [f for f in scene.fixtures if f.kind == "table"]
    if tables and cells.shape[0]:
        cells = fill_below(cells, max(float(f.hi[2]) for f in tables), v)
    return cells


def fill_below(cells: IntArray, table_top_m: float, voxel_m: float) -> IntArray:
    """Every voxel column filled from its highest seen voxel down to just above the table: the camera
    sees an object's top and near side only, and objects stand on the table, so what lies below a
    seen surface is solid. Without it a link could pass through a one-voxel shell between two
    checked samples."""
    floor = int(np.floor(table_top_m / voxel_m)) + 2  # the voxels within one voxel of the table are dropped
    top: dict[tuple[int, int], int] = {}
    for x, y, z in cells.tolist():
        if top.get((x, y), floor - 1) < z:
            top[(x, y)] = z
    rows = [(x, y, z) for (x, y), z_top in top.items() for z in range(min(floor, z_top), z_top + 1)]
    filled = np.unique(np.vstack([cells, np.asarray(rows, dtype=np.int64).reshape(-1, 3)]), axis=0)
    order = np.lexsort((filled[:, 2], filled[:, 1], filled[:, 0]))
    return filled[order]


def merge_boxes(lo: IntArray, hi: IntArray, axis: int) -> tuple[IntArray, IntArray]:
    """Merge boxes of voxels (inclusive integer corners (K, 3)) that touch end to end along ``axis``
    and have the same extent across it."""
    if lo.shape[0] < 2:
        return lo, hi
    others = [a for a in range(3) if a != axis]
    order = np.lexsort((lo[:, axis], hi[:, others[1]], lo[:, others[1]], hi[:, others[0]], lo[:, others[0]]))
    lo, hi = lo[order], hi[order]
    same = np.ones(lo.shape[0] - 1, dtype=bool)
    for a in others:
        same &= (lo[1:, a] == lo[:-1, a]) & (hi[1:, a] == hi[:-1, a])
    joins = same & (lo[1:, axis] == hi[:-1, axis] + 1)
    starts = np.flatnonzero(np.concatenate(([True], ~joins)))
    ends = np.concatenate((starts[1:], [lo.shape[0]])) - 1
    merged_lo, merged_hi = lo[starts], hi[starts].copy()
    merged_hi[:, axis] = hi[ends, axis]
    return merged_lo, merged_hi


def voxel_boxes(cells: IntArray) -> tuple[IntArray, IntArray]:
    """The voxels ``cells`` (K, 3) as fewer boxes that cover exactly them: runs along z merged along y,
    then along x. Returns inclusive integer corners (lo, hi), (B, 3) each."""
    lo, hi = cells, cells
    for axis in (2, 1, 0):
        lo, hi = merge_boxes(lo, hi, axis)
    return lo, hi
