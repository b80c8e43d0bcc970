"""Seeded tabletop scenes: table, tray, Panda and N catalog objects placed without overlap.

World frame: +Z up, metres, **z = 0 is the table surface**. The Panda base sits at the origin at
the table's back edge facing +x; objects lie in front of it 0.35-0.68 m away; the tray (the place
target) sits to the robot's left (+y). The same :class:`SceneSpec` always builds the same scene
(the draw uses ``numpy.random.default_rng(seed)`` and pybullet is deterministic in a fresh client).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pybullet as p
import pybullet_data

from core.geometry import matrix_to_quat_xyzw, pose_from_xyzw, quat_xyzw_to_matrix, rotation_about_z
from sim._untextured import untextured_urdf
from sim.catalog import CATALOG, CatalogEntry, get_entry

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
    settle_steps: physics steps run after placement.
    """

    seed: int = 0
    num_objects: int = 6
    graspable_only: bool = False
    categories: tuple[str, ...] | None = None
    entries: tuple[str, ...] | None = None
    unique_category_color: bool = True
    settle_steps: int = SETTLE_STEPS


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


def choose_entries(spec: SceneSpec, rng: np.random.Generator) -> list[CatalogEntry]:
    """The catalog entries this spec draws (deterministic given the rng state)."""
    if spec.entries is not None:
        return [get_entry(n) for n in spec.entries]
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
    while len(chosen) < spec.num_objects:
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
    if len(chosen) < spec.num_objects:
        raise ValueError(f"only {len(chosen)} distinct entries available for {spec}")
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
            if any(math.hypot(x - px, y - py) < r + pr + OBJECT_GAP_M for (px, py, _), pr in zip(placed, radii)):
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


def body_pose(client: int, body: int) -> FloatArray:
    pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=client)
    return pose_from_xyzw(pos, orn)


def build_scene(client: int, spec: SceneSpec) -> BuiltScene:
    """Build ``spec`` into an empty client (gravity, timestep and plugins already set by the caller)."""
    rng = np.random.default_rng(spec.seed)
    entries = choose_entries(spec, rng)
    layout = sample_layout(entries, rng)

    hx, hy, hz = TABLE_HALF_EXTENTS
    t_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], physicsClientId=client)
    t_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, hz], rgbaColor=[0.72, 0.62, 0.48, 1.0], physicsClientId=client)
    table = p.createMultiBody(0.0, t_col, t_vis, [TABLE_CENTER_XY[0], TABLE_CENTER_XY[1], TABLE_HEIGHT - hz], physicsClientId=client)
    p.changeDynamics(table, -1, lateralFriction=0.8, physicsClientId=client)

    tray = p.loadURDF(
        str(Path(pybullet_data.getDataPath()) / "tray" / "traybox.urdf"),
        [TRAY_CENTER_XY[0], TRAY_CENTER_XY[1], TRAY_ORIGIN_Z],
        globalScaling=TRAY_SCALE,
        useFixedBase=True,
        physicsClientId=client,
    )
    p.changeVisualShape(tray, -1, rgbaColor=list(TRAY_RGBA), textureUniqueId=-1, physicsClientId=client)
    robot = p.loadURDF(
        str(panda_urdf_path()),
        list(ROBOT_BASE_POSITION),
        [0.0, 0.0, 0.0, 1.0],
        useFixedBase=True,
        flags=p.URDF_USE_SELF_COLLISION_EXCLUDE_PARENT,
        physicsClientId=client,
    )

    bodies: list[int] = []
    for e, (x, y, yaw) in zip(entries, layout):
        rot = rotation_about_z(yaw) @ quat_xyzw_to_matrix(e.base_orientation_xyzw)
        body = _create_body(client, e, (x, y, 0.3), matrix_to_quat_xyzw(rot))
        _rest_on_table(client, body, (x, y))
        bodies.append(body)

    tray_region = TrayRegion(
        center=np.array([TRAY_CENTER_XY[0], TRAY_CENTER_XY[1], TRAY_FLOOR_Z]),
        inner_half_extents=(TRAY_INNER_HALF, TRAY_INNER_HALF),
        outer_half_extents=(TRAY_OUTER_HALF, TRAY_OUTER_HALF),
        floor_z=TRAY_FLOOR_Z,
        top_z=TRAY_TOP_Z,
    )
    return BuiltScene(
        client=client,
        table_body=table,
        tray_body=tray,
        robot_body=robot,
        object_bodies=bodies,
        entries=entries,
        tray=tray_region,
        body_to_object={b: i for i, b in enumerate(bodies)},
    )


def snapshot_objects(scene: BuiltScene) -> list[SceneObject]:
    """Ground-truth SceneObjects at the bodies' current poses."""
    return [
        SceneObject(object_id=i, entry=e, pose=body_pose(scene.client, b))
        for i, (e, b) in enumerate(zip(scene.entries, scene.object_bodies))
    ]
