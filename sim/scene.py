"""Seeded tabletop scenes: table, tray, Panda and N objects.

World frame: +Z up, metres, **z = 0 is the table surface**. The Panda base sits at the origin at
the table's back edge facing +x; objects lie in front of it 0.35-0.68 m away; the tray (the place
target) sits to the robot's left (+y). The same :class:`SceneSpec` always builds the same scene
(the draw uses ``numpy.random.default_rng(seed)`` and pybullet is deterministic in a fresh client).

Scene kinds (``SceneSpec.kind``):

- ``spread``: upright, random yaw, at least 2 cm apart over the whole placing region (the console's
  default; unchanged for every existing seed).
- ``pile`` (the VGN / GIGA clutter protocol): a box of walls (:data:`PILE_BOX_INNER_M` inside) stands in
  the 30 cm clutter workspace; the objects, at random orientations (and, for random objects, the
  protocol's random scale 0.8-1.0), are dropped one by one from :data:`PILE_DROP_HEIGHT_M` over its middle
  third, each left to come to rest; then the box is removed, everything settles again, and objects
  that left the workspace are removed (so some rounds hold fewer).
- ``packed`` (the protocol too): upright, random yaw (random objects at scale 0.7-0.9), centres drawn in
  the middle of the workspace (+-:data:`PACKED_HALF_M`); a placement closer than :data:`PACKED_MIN_GAP_M`
  to an object already placed is rejected and that candidate dropped, up to :data:`PACKED_MAX_ATTEMPTS`
  attempts (so some rounds hold fewer).

Object sets (``SceneSpec.object_set``): ``catalog`` (``sim.catalog``, at their catalogued sizes) or
``random`` (``sim.random_objects``: pybullet_data's random_urdfs, from the split ``random_ids`` names).
In pile and packed scenes the Panda is loaded after the objects have settled (it has no controller
yet while the scene is built); body ids are internal either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt
import pybullet as p
import pybullet_data

from core.geometry import matrix_to_quat_xyzw, pose_from_xyzw, quat_xyzw_to_matrix, rotation_about_z
from sim._untextured import row_aligned_urdf, untextured_urdf
from sim.catalog import CATALOG, CatalogEntry, get_entry
from sim.random_objects import (
    RandomSplit,
    parse_random_name,
    random_entry,
    random_object_vertices,
    split_ids,
    split_of,
)

FloatArray = npt.NDArray[np.float64]

TABLE_HEIGHT = 0.0  # z of the table surface in the world frame
TABLE_HALF_EXTENTS = (0.65, 0.80, 0.025)
TABLE_CENTER_XY = (0.45, 0.0)
ROBOT_BASE_POSITION = (0.0, 0.0, TABLE_HEIGHT)
TRAY_CENTER_XY = (0.22, 0.50)
TRAY_SCALE = 0.5
# traybox.urdf at scale 1: 0.602 x 0.602 x 0.1387 AABB, floor top 0.015 above its origin, bottom
# 0.0104 below it. Scaled by TRAY_SCALE.
TRAY_ORIGIN_Z = TABLE_HEIGHT + 0.0104 * TRAY_SCALE
TRAY_FLOOR_Z = TRAY_ORIGIN_Z + 0.015 * TRAY_SCALE
TRAY_TOP_Z = TRAY_ORIGIN_Z + (0.1387 - 0.0104) * TRAY_SCALE
TRAY_OUTER_HALF = 0.301 * TRAY_SCALE
TRAY_INNER_HALF = 0.10
TRAY_RGBA = (0.55, 0.72, 0.85, 1.0)  # plain steel blue, outside the object palette  # usable floor half-width for placing (walls slope inwards)

# Object placement region.
PLACE_X = (0.30, 0.70)
PLACE_Y = (-0.36, 0.30)
REACH_RADIUS = (0.35, 0.68)
OBJECT_GAP_M = 0.02
SETTLE_STEPS = 300

SceneKind = Literal["spread", "packed", "pile"]
ObjectSet = Literal["catalog", "random"]

# Clutter (pile / packed): the protocol's 30 cm square workspace, in front of the robot where spread
# objects go (every point within REACH_RADIUS of the base, in the camera's view, clear of the tray).
CLUTTER_CENTER_XY = (0.50, -0.04)
CLUTTER_WORKSPACE_M = 0.30
PILE_BOX_INNER_M = 0.26  # VGN: its box.urdf at scale 1.3, 2 cm in from the workspace's sides
PILE_BOX_WALL_HEIGHT_M = 0.12
PILE_BOX_WALL_THICKNESS_M = 0.01
PILE_DROP_HEIGHT_M = 0.20  # the AABB centre of each dropped object, above the table
PILE_SCALE_RANGE = (0.8, 1.0)
PACKED_SCALE_RANGE = (0.7, 0.9)
SPREAD_SCALE_RANGE = (0.8, 1.0)
PACKED_HALF_M = 0.07  # VGN: centres in 0.08-0.22 of the 0.30 workspace
PACKED_MAX_ATTEMPTS = 12
PACKED_MIN_GAP_M = 0.003
REST_LINEAR_TOL = 0.01  # m/s
REST_ANGULAR_TOL = 0.1  # rad/s
REST_CHECK_EVERY = 24  # steps (0.1 s at 240 Hz)
DROP_REST_STEPS = 240  # VGN waits up to 1 s per dropped object
FINAL_REST_STEPS = 720


def panda_urdf_path() -> Path:
    """Path of the Panda URDF shipped in pybullet_data."""
    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


@dataclass(frozen=True)
class SceneSpec:
    """What scene to build.

    seed: drives object choice, placement and yaw. num_objects: how many objects (ignored when
    ``entries`` is given). graspable_only: draw only objects the gripper can hold. categories:
    restrict the draw to these categories. entries: explicit catalog names (placed in order).
    unique_category_color: avoid two objects of the same category and colour (unambiguous queries).
    settle_steps: physics steps run after placement (with the arm holding its home pose).
    kind: 'spread' (today's layout), 'pile' or 'packed' (the clutter protocol; see the module).
    object_set: 'catalog' or 'random' (pybullet_data's random_urdfs; graspable_only, categories and
    unique_category_color do not apply). random_ids: which split random objects come from, 'dev'
    (0-899) or 'heldout' (900-999); explicit ``entries`` such as ``"random_042"`` must be in it too.
    """

    seed: int = 0
    num_objects: int = 6
    graspable_only: bool = False
    categories: tuple[str, ...] | None = None
    entries: tuple[str, ...] | None = None
    unique_category_color: bool = True
    settle_steps: int = SETTLE_STEPS
    kind: SceneKind = "spread"
    object_set: ObjectSet = "catalog"
    random_ids: RandomSplit = "dev"

    def __post_init__(self) -> None:
        if self.kind not in get_args(SceneKind):
            raise ValueError(f"unknown scene kind {self.kind!r}; expected one of {get_args(SceneKind)}")
        if self.object_set not in get_args(ObjectSet):
            raise ValueError(f"unknown object set {self.object_set!r}; expected one of {get_args(ObjectSet)}")
        split_ids(self.random_ids)  # raises on an unknown split
        for name in self.entries or ():
            rid = parse_random_name(name)
            if (rid is not None) != (self.object_set == "random"):
                raise ValueError(f"entry {name!r} is not in object set {self.object_set!r}")
            if rid is not None and split_of(rid) != self.random_ids:
                raise ValueError(f"entry {name!r} is not in the {self.random_ids!r} random ids")


@dataclass
class SceneObject:
    """One object in the scene (ground truth). object_id is the project's id (0..N-1), never a
    pybullet body id. pose: 4x4 world pose of the body frame after settling."""

    object_id: int
    entry: CatalogEntry
    pose: FloatArray

    @property
    def position(self) -> FloatArray:
        return self.pose[:3, 3].copy()


@dataclass(frozen=True)
class TrayRegion:
    """The tray, as the executor and planners need it (world frame)."""

    center: FloatArray
    inner_half_extents: tuple[float, float]
    outer_half_extents: tuple[float, float]
    floor_z: float
    top_z: float

    def contains_xy(self, xy: npt.ArrayLike, margin: float = 0.0) -> bool:
        d = np.abs(np.asarray(xy, dtype=np.float64)[:2] - self.center[:2])
        return bool(d[0] <= self.outer_half_extents[0] - margin and d[1] <= self.outer_half_extents[1] - margin)

    def holds(self, lo: npt.ArrayLike, hi: npt.ArrayLike) -> bool:
        """Whether an object with this world AABB rests in the tray: its centre inside the footprint,
        its bottom below the rim and its top not far above it (not balanced on a wall)."""
        lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
        centre = (lo_a + hi_a) / 2.0
        return bool(self.contains_xy(centre, margin=0.01) and lo_a[2] < self.top_z and hi_a[2] < self.top_z + 0.15)


@dataclass
class BuiltScene:
    """Handles of a scene built in one pybullet client (internal to ``sim``)."""

    client: int
    table_body: int
    tray_body: int
    robot_body: int
    object_bodies: list[int]
    entries: list[CatalogEntry]
    tray: TrayRegion
    body_to_object: dict[int, int] = field(default_factory=dict)
    kind: SceneKind = "spread"
    stats: dict[str, int] = field(default_factory=dict)  # pile / packed: attempts, rejected, removed, steps


def choose_entries(spec: SceneSpec, rng: np.random.Generator) -> list[CatalogEntry]:
    """The catalog entries this spec draws (deterministic given the rng state)."""
    if spec.entries is not None:
        return [get_entry(n) for n in spec.entries]
    chosen = _draw_catalog(spec, rng, spec.num_objects)
    if len(chosen) < spec.num_objects:
        raise ValueError(f"only {len(chosen)} distinct entries available for {spec}")
    return chosen


def _draw_catalog(spec: SceneSpec, rng: np.random.Generator, count: int) -> list[CatalogEntry]:
    """Up to ``count`` distinct catalog entries, categories balanced (fewer when the pool runs out)."""
    pool = [
        e
        for e in CATALOG
        if (not spec.graspable_only or e.graspable) and (spec.categories is None or e.category in spec.categories)
    ]
    if not pool:
        raise ValueError(f"no catalog entry matches {spec}")
    # Balance categories: each draw takes a category used least so far, then an entry in it.
    by_cat: dict[str, list[CatalogEntry]] = {}
    for e in pool:
        by_cat.setdefault(e.category, []).append(e)
    cats = sorted(by_cat)
    uses = {c: 0 for c in cats}
    chosen: list[CatalogEntry] = []
    seen: set[tuple[str, str]] = set()
    names: set[str] = set()
    while len(chosen) < count:
        options = [
            (c, e)
            for c in cats
            for e in by_cat[c]
            if e.name not in names and not (spec.unique_category_color and (e.category, e.color) in seen)
        ]
        if not options:
            break
        least = min(uses[c] for c, _ in options)
        cat_opts = sorted({c for c, _ in options if uses[c] == least})
        cat = cat_opts[int(rng.integers(len(cat_opts)))]
        in_cat = [e for c, e in options if c == cat]
        e = in_cat[int(rng.integers(len(in_cat)))]
        chosen.append(e)
        names.add(e.name)
        seen.add((e.category, e.color))
        uses[cat] += 1
    return chosen


def sample_layout(entries: list[CatalogEntry], rng: np.random.Generator, max_tries: int = 500) -> list[tuple[float, float, float]]:
    """(x, y, yaw) per entry: inside reach, clear of the tray, the robot and each other."""
    placed: list[tuple[float, float, float]] = []
    radii: list[float] = []
    tray_c = np.array(TRAY_CENTER_XY)
    for e in entries:
        r = e.footprint_radius_m
        for _ in range(max_tries):
            x = float(rng.uniform(*PLACE_X))
            y = float(rng.uniform(*PLACE_Y))
            yaw = float(rng.uniform(-math.pi, math.pi))
            dist = math.hypot(x, y)
            if not (REACH_RADIUS[0] + r * 0.5 <= dist <= REACH_RADIUS[1]):
                continue
            d_tray = np.abs(np.array([x, y]) - tray_c)
            if d_tray[0] < TRAY_OUTER_HALF + r + 0.03 and d_tray[1] < TRAY_OUTER_HALF + r + 0.03:
                continue
            if any(math.hypot(x - px, y - py) < r + pr + OBJECT_GAP_M for (px, py, _), pr in zip(placed, radii, strict=True)):
                continue
            placed.append((x, y, yaw))
            radii.append(r)
            break
        else:
            raise RuntimeError(f"could not place {e.name} without overlap after {max_tries} tries")
    return placed


def _create_body(client: int, e: CatalogEntry, position: tuple[float, float, float], quat: FloatArray) -> int:
    if e.shape == "mesh":
        assert e.urdf is not None
        body = p.loadURDF(
            str(untextured_urdf(e.urdf)),
            position,
            list(quat),
            globalScaling=e.scale,
            physicsClientId=client,
        )
        for shape in p.getVisualShapeData(body, physicsClientId=client):
            p.changeVisualShape(
                body, shape[1], shapeIndex=-1, rgbaColor=list(e.rgba), physicsClientId=client
            )
        inertia = e.mass_kg * (e.dims_m[0] ** 2 + e.dims_m[1] ** 2 + e.dims_m[2] ** 2) / 18.0
        p.changeDynamics(body, -1, mass=e.mass_kg, localInertiaDiagonal=[inertia] * 3, physicsClientId=client)
    elif e.shape == "urdf":
        # As it is (mass, inertia and material from the URDF); the colour is set again explicitly so the
        # render and the entry's ground truth cannot drift apart.
        assert e.urdf is not None
        body = p.loadURDF(
            str(Path(pybullet_data.getDataPath()) / e.urdf),
            position,
            list(quat),
            globalScaling=e.scale,
            physicsClientId=client,
        )
        p.changeVisualShape(body, -1, rgbaColor=list(e.render_rgba), physicsClientId=client)
    else:
        dx, dy, dz = e.dims_m
        if e.shape == "box":
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[dx / 2, dy / 2, dz / 2], physicsClientId=client)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[dx / 2, dy / 2, dz / 2], rgbaColor=list(e.rgba), physicsClientId=client)
        elif e.shape == "cylinder":
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=dx / 2, height=dz, physicsClientId=client)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=dx / 2, length=dz, rgbaColor=list(e.rgba), physicsClientId=client)
        elif e.shape == "sphere":
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=dx / 2, physicsClientId=client)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=dx / 2, rgbaColor=list(e.rgba), physicsClientId=client)
        else:
            raise ValueError(f"unknown shape {e.shape!r}")
        body = p.createMultiBody(e.mass_kg, col, vis, position, list(quat), physicsClientId=client)
    p.changeDynamics(
        body,
        -1,
        lateralFriction=e.lateral_friction,
        rollingFriction=e.rolling_friction,
        spinningFriction=0.002,
        physicsClientId=client,
    )
    return body


def _rest_on_table(client: int, body: int, xy: tuple[float, float]) -> None:
    """Shift the body so its AABB bottom touches the table and its AABB centre is at ``xy``."""
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    lo, hi = p.getAABB(body, -1, physicsClientId=client)
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    new = (pos[0] + xy[0] - cx, pos[1] + xy[1] - cy, pos[2] + TABLE_HEIGHT + 0.0005 - lo[2])
    p.resetBasePositionAndOrientation(body, new, orn, physicsClientId=client)


def _set_down(client: int, body: int, e: CatalogEntry, xy: tuple[float, float], rot: FloatArray) -> None:
    """Place ``body`` (random object ``e``) in orientation ``rot`` with its lowest vertex 1 mm above the
    table and its footprint centred at ``xy``. Exact, from the mesh: the AABB of a rotated compound body
    is loose by up to ~2 cm, and setting one down by it drops it from that high."""
    assert e.random_id is not None
    verts = random_object_vertices(e.random_id) @ (np.asarray(rot, dtype=np.float64) * e.scale).T
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    pos = (xy[0] - (lo[0] + hi[0]) / 2.0, xy[1] - (lo[1] + hi[1]) / 2.0, TABLE_HEIGHT + 0.001 - lo[2])
    p.resetBasePositionAndOrientation(body, pos, list(matrix_to_quat_xyzw(rot)), physicsClientId=client)


def _place_upright(client: int, e: CatalogEntry, xy: tuple[float, float], yaw: float) -> int:
    """Create ``e`` standing in its base orientation turned by ``yaw``, resting on the table at ``xy``."""
    rot = rotation_about_z(yaw) @ quat_xyzw_to_matrix(e.base_orientation_xyzw)
    body = _create_body(client, e, (xy[0], xy[1], 0.3), matrix_to_quat_xyzw(rot))
    if e.random_id is not None:
        _set_down(client, body, e, xy, rot)
    else:
        _rest_on_table(client, body, xy)
    return body


def body_pose(client: int, body: int) -> FloatArray:
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return pose_from_xyzw(pos, orn)


def _load_fixtures(client: int) -> tuple[int, int]:
    """The table and the tray (bodies in this order)."""
    hx, hy, hz = TABLE_HALF_EXTENTS
    t_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
    t_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[0.72, 0.62, 0.48, 1.0], physicsClientId=client)
    table = p.createMultiBody(0.0, t_col, t_vis, [TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], TABLE_HEIGHT - hz], physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=0.8, physicsClientId=client)

    tray = p.loadURDF(
        str(row_aligned_urdf("tray/traybox.urdf")),  # the original's texture crashes the EGL plugin now and then
        [TRAY_CENTER_XY[0], TRAY_CENTER_XY[1], TRAY_ORIGIN_Z],
        globalScaling=TRAY_SCALE,
        useFixedBase=True,
        physicsClientId=client,
    )
    p.changeVisualShape(tray, -1, rgbaColor=list(TRAY_RGBA), textureUniqueId=-1, physicsClientId=client)
    return table, tray


def _load_robot(client: int) -> int:
    return p.loadURDF(
        str(panda_urdf_path()),
        list(ROBOT_BASE_POSITION),
        [0.0, 0.0, 0.0, 1.0],
        useFixedBase=True,
        flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
        physicsClientId=client,
    )


def _tray_region() -> TrayRegion:
    return TrayRegion(
        center=np.array([TRAY_CENTER_XY[0], TRAY_CENTER_XY[1], TRAY_FLOOR_Z]),
        inner_half_extents=(TRAY_INNER_HALF, TRAY_INNER_HALF),
        outer_half_extents=(TRAY_OUTER_HALF, TRAY_OUTER_HALF),
        floor_z=TRAY_FLOOR_Z,
        top_z=TRAY_TOP_Z,
    )


def build_scene(client: int, spec: SceneSpec) -> BuiltScene:
    """Build ``spec`` into an empty client (gravity, timestep and plugins already set by the caller)."""
    rng = np.random.default_rng(spec.seed)
    if spec.kind != "spread":
        return _build_clutter(client, spec, rng)
    if spec.object_set == "random":
        entries = _random_entries(random_ids_for(spec, rng, spec.num_objects), rng, SPREAD_SCALE_RANGE)
    else:
        entries = choose_entries(spec, rng)
    layout = sample_layout(entries, rng)

    table, tray = _load_fixtures(client)
    robot = _load_robot(client)

    bodies = [_place_upright(client, e, (x, y), yaw) for e, (x, y, yaw) in zip(entries, layout, strict=True)]

    return BuiltScene(
        client=client,
        table_body=table,
        tray_body=tray,
        robot_body=robot,
        object_bodies=bodies,
        entries=entries,
        tray=_tray_region(),
        body_to_object={b: i for i, b in enumerate(bodies)},
    )


# ---------------------------------------------------------------------------------------- clutter
def random_ids_for(spec: SceneSpec, rng: np.random.Generator, count: int) -> list[int]:
    """The random ids a spec draws: its explicit entries (checked against its split by SceneSpec), else
    ``count`` distinct ids from its split (``random_ids``), never from the other."""
    if spec.entries is not None:
        ids = [parse_random_name(n) for n in spec.entries]
        return [i for i in ids if i is not None]
    pool = np.asarray(split_ids(spec.random_ids))
    if count > len(pool):
        raise ValueError(f"{count} random objects asked for; the {spec.random_ids!r} split has {len(pool)}")
    return [int(i) for i in rng.choice(pool, size=count, replace=False)]


def _random_entries(ids: list[int], rng: np.random.Generator, factor_range: tuple[float, float]) -> list[CatalogEntry]:
    return [_random_entry(i, float(rng.uniform(*factor_range))) for i in ids]


def _random_entry(random_id: int, factor: float) -> CatalogEntry:
    """A random object's entry standing in its rest pose (its upright, see random_rest_orientation)."""
    return random_entry(random_id, factor, random_rest_orientation(random_id))


REST_POSE_STEPS = 480  # 2 s per round
REST_POSE_ROUNDS = 6


def _axis_rotation(axis: tuple[float, float, float], angle: float) -> FloatArray:
    a = np.asarray(axis, dtype=np.float64)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * k + (1.0 - math.cos(angle)) * (k @ k)


@cache
def random_rest_orientation(random_id: int) -> tuple[float, float, float, float]:
    """The upright of a random object: the orientation (xyzw) it comes to rest in when set down on a flat
    floor in its URDF orientation (many blobs topple from that), turned about z so that its footprint's
    axis-aligned box is smallest. Computed once per id in a private pybullet client, so it does not depend
    on the scene being built (deterministic; cached)."""
    entry = random_entry(random_id)
    rot = np.eye(3)
    client = p.connect(p.DIRECT)
    try:
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=client)
        p.setTimeStep(1.0 / 240.0, physicsClientId=client)  # the world's rate (sim.robot.SIM_HZ)
        floor_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[1.0, 1.0, 0.025], physicsClientId=client)
        floor = p.createMultiBody(0.0, floor_col, -1, [0.0, 0.0, TABLE_HEIGHT - 0.025], physicsClientId=client)
        p.changeDynamics(floor, -1, lateralFriction=0.8, physicsClientId=client)
        body = _create_body(client, entry, (0.0, 0.0, 0.3), np.array([0.0, 0.0, 0.0, 1.0]))
        # Set down, let it settle, set it down again in the pose it reached: done when that pose holds, for
        # a fixed time (a body balanced on an edge starts to fall slowly, so velocities would say "rest"),
        # with a small tilt added each time (a pose that a 3 degree nudge topples is not an upright).
        for k in range(REST_POSE_ROUNDS):
            nudge = _axis_rotation((1.0, 0.0, 0.0) if k % 2 else (0.0, 1.0, 0.0), math.radians(3.0)) if k else np.eye(3)
            _set_down(client, body, entry, (0.0, 0.0), nudge @ rot)
            p.resetBaseVelocity(body, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], physicsClientId=client)
            for _ in range(REST_POSE_STEPS):
                p.stepSimulation(physicsClientId=client)
            _, q = p.getBasePositionAndOrientation(body, physicsClientId=client)
            new = quat_xyzw_to_matrix(q)
            moved = float(np.degrees(np.arccos(np.clip((new @ rot.T)[2, 2], -1.0, 1.0))))
            rot = new
            if k and moved < 1.5:
                break
    finally:
        p.disconnect(physicsClientId=client)
    verts = random_object_vertices(random_id) @ rot.T

    def footprint(deg: int) -> float:
        xy = verts[:, :2] @ rotation_about_z(math.radians(deg))[:2, :2].T
        ext = xy.max(axis=0) - xy.min(axis=0)
        return float(ext[0] * ext[1])

    best = min(range(180), key=footprint)
    x, y, z, w = (float(v) for v in matrix_to_quat_xyzw(rotation_about_z(math.radians(best)) @ rot))
    return (x, y, z, w)


def _catalog_candidates(spec: SceneSpec, rng: np.random.Generator, count: int) -> list[CatalogEntry]:
    if spec.entries is not None:
        return [get_entry(n) for n in spec.entries]
    chosen = _draw_catalog(spec, rng, count)
    if len(chosen) < spec.num_objects:
        raise ValueError(f"only {len(chosen)} distinct entries available for {spec}")
    return chosen


def random_rotation(rng: np.random.Generator) -> FloatArray:
    """A rotation matrix drawn uniformly from SO(3) (normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return quat_xyzw_to_matrix(q)


def _aabb(client: int, body: int) -> tuple[FloatArray, FloatArray]:
    lo, hi = p.getAABB(body, -1, physicsClientId=client)
    return np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)


def _move_aabb_center(client: int, body: int, target: tuple[float, float, float]) -> None:
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    lo, hi = _aabb(client, body)
    new = np.asarray(pos) + np.asarray(target) - (lo + hi) / 2.0
    p.resetBasePositionAndOrientation(body, new.tolist(), orn, physicsClientId=client)


def in_clutter_workspace(lo: npt.ArrayLike, hi: npt.ArrayLike) -> bool:
    """Is an object with this world AABB where the clutter protocol keeps it: its centre inside the 30 cm
    workspace square and the arm's reach, and on the table (not fallen off it; the AABB of a rotated
    compound body is loose by centimetres, so its centre is tested, not its bottom)."""
    lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    c = (lo_a + hi_a) / 2.0
    half = CLUTTER_WORKSPACE_M / 2.0
    inside = abs(c[0] - CLUTTER_CENTER_XY[0]) <= half and abs(c[1] - CLUTTER_CENTER_XY[1]) <= half
    reach = REACH_RADIUS[0] <= math.hypot(c[0], c[1]) <= REACH_RADIUS[1]
    return bool(inside and reach and c[2] > TABLE_HEIGHT - 0.02)


def _wait_for_rest(client: int, bodies: list[int], max_steps: int, min_steps: int = 0) -> int:
    """Step until every body is at rest (checked every REST_CHECK_EVERY steps, from ``min_steps`` on) or
    ``max_steps``; returns the steps run."""
    steps = 0
    while steps < max_steps:
        n = min(REST_CHECK_EVERY, max_steps - steps)
        for _ in range(n):
            p.stepSimulation(physicsClientId=client)
        steps += n
        if steps < min_steps:
            continue
        moving = False
        for b in bodies:
            lin, ang = p.getBaseVelocity(b, physicsClientId=client)
            if np.linalg.norm(lin) > REST_LINEAR_TOL or np.linalg.norm(ang) > REST_ANGULAR_TOL:
                moving = True
                break
        if not moving:
            break
    return steps


def _create_pile_box(client: int) -> int:
    """A static open box of four walls, PILE_BOX_INNER_M inside, centred in the clutter workspace."""
    half_in = PILE_BOX_INNER_M / 2.0
    t, h = PILE_BOX_WALL_THICKNESS_M, PILE_BOX_WALL_HEIGHT_M
    off, long_half = half_in + t / 2.0, half_in + t
    halves = [[t / 2, long_half, h / 2], [t / 2, long_half, h / 2], [long_half, t / 2, h / 2], [long_half, t / 2, h / 2]]
    frames = [[off, 0.0, h / 2], [-off, 0.0, h / 2], [0.0, off, h / 2], [0.0, -off, h / 2]]
    col = p.createCollisionShapeArray(
        [p.GEOM_BOX] * 4, halfExtents=halves, collisionFramePositions=frames, physicsClientId=client
    )
    vis = p.createVisualShapeArray(
        [p.GEOM_BOX] * 4, halfExtents=halves, visualFramePositions=frames, rgbaColors=[[0.6, 0.6, 0.6, 1.0]] * 4,
        physicsClientId=client,
    )
    return p.createMultiBody(
        0.0, col, vis, [CLUTTER_CENTER_XY[0], CLUTTER_CENTER_XY[1], TABLE_HEIGHT], physicsClientId=client
    )


def _keep_in_workspace(
    client: int, bodies: list[int], entries: list[CatalogEntry]
) -> tuple[list[int], list[CatalogEntry], int]:
    """Remove the bodies that left the workspace; (kept bodies, their entries, how many removed)."""
    kept_b: list[int] = []
    kept_e: list[CatalogEntry] = []
    for b, e in zip(bodies, entries, strict=True):
        if in_clutter_workspace(*_aabb(client, b)):
            kept_b.append(b)
            kept_e.append(e)
        else:
            p.removeBody(b, physicsClientId=client)
    return kept_b, kept_e, len(bodies) - len(kept_b)


def _build_pile(client: int, spec: SceneSpec, rng: np.random.Generator) -> tuple[list[int], list[CatalogEntry], dict[str, int]]:
    if spec.object_set == "random":
        ids: list[int] = random_ids_for(spec, rng, spec.num_objects)
        cands: list[CatalogEntry | int] = list(ids)
    else:
        cands = list(_catalog_candidates(spec, rng, spec.num_objects))
    box = _create_pile_box(client)
    bodies: list[int] = []
    entries: list[CatalogEntry] = []
    steps = 0
    third = CLUTTER_WORKSPACE_M / 6.0  # the middle third of the workspace: centre +- 1/6 of its size
    for cand in cands:
        rot = random_rotation(rng)
        x = CLUTTER_CENTER_XY[0] + float(rng.uniform(-third, third))
        y = CLUTTER_CENTER_XY[1] + float(rng.uniform(-third, third))
        e = _random_entry(cand, float(rng.uniform(*PILE_SCALE_RANGE))) if isinstance(cand, int) else cand
        body = _create_body(client, e, (x, y, TABLE_HEIGHT + PILE_DROP_HEIGHT_M), matrix_to_quat_xyzw(rot))
        _move_aabb_center(client, body, (x, y, TABLE_HEIGHT + PILE_DROP_HEIGHT_M))
        bodies.append(body)
        entries.append(e)
        steps += _wait_for_rest(client, bodies, DROP_REST_STEPS)
    p.removeBody(box, physicsClientId=client)
    steps += _wait_for_rest(client, bodies, FINAL_REST_STEPS)
    bodies, entries, removed = _keep_in_workspace(client, bodies, entries)
    stats = {"attempts": len(cands), "rejected": 0, "removed": removed, "steps": steps, "box_body": box}
    return bodies, entries, stats


def _build_packed(client: int, spec: SceneSpec, rng: np.random.Generator) -> tuple[list[int], list[CatalogEntry], dict[str, int]]:
    n_cands = max(spec.num_objects, PACKED_MAX_ATTEMPTS)
    if spec.object_set == "random":
        pool = split_ids(spec.random_ids)
        cands: list[CatalogEntry | int] = list(random_ids_for(spec, rng, min(n_cands, len(pool))))
    else:
        cands = list(_catalog_candidates(spec, rng, n_cands))
    bodies: list[int] = []
    entries: list[CatalogEntry] = []
    attempts = rejected = removed = steps = 0
    for cand in cands:
        if len(bodies) >= spec.num_objects or attempts >= PACKED_MAX_ATTEMPTS:
            break
        attempts += 1
        x = CLUTTER_CENTER_XY[0] + float(rng.uniform(-PACKED_HALF_M, PACKED_HALF_M))
        y = CLUTTER_CENTER_XY[1] + float(rng.uniform(-PACKED_HALF_M, PACKED_HALF_M))
        yaw = float(rng.uniform(0.0, 2.0 * math.pi))
        e = _random_entry(cand, float(rng.uniform(*PACKED_SCALE_RANGE))) if isinstance(cand, int) else cand
        body = _place_upright(client, e, (x, y), yaw)
        if any(p.getClosestPoints(body, other, PACKED_MIN_GAP_M, physicsClientId=client) for other in bodies):
            p.removeBody(body, physicsClientId=client)
            rejected += 1
            continue
        bodies.append(body)
        entries.append(e)
        steps += _wait_for_rest(client, bodies, DROP_REST_STEPS)
        bodies, entries, gone = _keep_in_workspace(client, bodies, entries)
        removed += gone
    return bodies, entries, {"attempts": attempts, "rejected": rejected, "removed": removed, "steps": steps}


def _build_clutter(client: int, spec: SceneSpec, rng: np.random.Generator) -> BuiltScene:
    table, tray = _load_fixtures(client)
    if spec.kind == "pile":
        bodies, entries, stats = _build_pile(client, spec, rng)
    else:
        bodies, entries, stats = _build_packed(client, spec, rng)
    robot = _load_robot(client)
    return BuiltScene(
        client=client,
        table_body=table,
        tray_body=tray,
        robot_body=robot,
        object_bodies=bodies,
        entries=entries,
        tray=_tray_region(),
        body_to_object={b: i for i, b in enumerate(bodies)},
        kind=spec.kind,
        stats=stats,
    )


def snapshot_objects(scene: BuiltScene) -> list[SceneObject]:
    """Ground-truth SceneObjects at the bodies' current poses."""
    return [
        SceneObject(object_id=i, entry=e, pose=body_pose(scene.client, b))
        for i, (e, b) in enumerate(zip(scene.entries, scene.object_bodies, strict=True))
    ]
