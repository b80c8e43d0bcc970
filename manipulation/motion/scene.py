"""The planning scene: what the arm must keep clear of, checked with coal through Pinocchio.

Three kinds of obstacle, as MoveIt's planning scene holds them: the cell's fixtures (table, tray floor
and walls) as boxes; the observed scene (the camera's points without the target) as an octree; and
the arm itself (self-collision between links that are not neighbours). The points of the target's
skin (within a voxel of the target's own points) and the table's surface are dropped from the octree:
the hand must reach the target, and the table is already a box.

Each check asks one set of collision pairs: ``free`` (every link against everything, a margin kept
from the observed scene), ``near`` (the guarded line in to the grasp: no margin, and the fingers are
not checked against the observed scene: the guarded move stops at their first contact, and the twin
judges how far short of the grasp that is), ``held`` (carrying: the fingers hold
the object, so they are not checked against the observed scene) and ``reach`` (is a grasp pose
reachable: the arm without its fingers against the fixtures, with a margin).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import coal  # pyright: ignore[reportMissingImports]
import numpy as np
import numpy.typing as npt
import pinocchio as pin  # pyright: ignore[reportMissingImports]  (under cmeel's prefix, found through a .pth pyright does not run)
from scipy.spatial import cKDTree  # pyright: ignore[reportAttributeAccessIssue]

from core.cell import Fixture
from manipulation.motion.robot import RobotModel

FloatArray = npt.NDArray[np.float64]

CheckMode = Literal["free", "near", "held", "reach"]
OCTREE_RESOLUTION_M = 0.01
FREE_MARGIN_M = 0.005
"""Free motions keep this far from the observed scene and the fixtures."""
REACH_MARGIN_M = 0.01
"""A reachable grasp keeps the arm (the gripper aside: the grasp planner checks it) this far from the
fixtures, at the grasp and at the pre-grasp pose."""
TABLE_SURFACE_BAND_M = 0.012
"""Observed points this close above the table top are the table itself (the table is a box)."""
GRIPPER_LINKS = ("panda_hand", "panda_leftfinger", "panda_rightfinger")
"""Links that touch or come close to the target and its neighbours on a straight line in."""
FINGER_LINKS = ("panda_leftfinger", "panda_rightfinger")
"""Links the grasp planner checks itself, with its own finger model: not asked again by ``reach``."""
BASE_LINKS = ("panda_link0", "panda_link1")
"""Links that stand on the table: never checked against it."""


@dataclass(frozen=True)
class Collision:
    """The first colliding pair: link and obstacle names."""

    link: str
    obstacle: str

    def describe(self) -> str:
        return f"the {link_words(self.link)} would hit {obstacle_words(self.obstacle)}"


def link_words(link: str) -> str:
    """A Panda link in operator words."""
    name = link.removesuffix("_0")
    words = {
        "panda_link0": "base", "panda_link1": "shoulder", "panda_link2": "shoulder", "panda_link3": "upper arm",
        "panda_link4": "elbow", "panda_link5": "forearm", "panda_link6": "wrist", "panda_link7": "wrist",
        "panda_hand": "hand", "panda_leftfinger": "left finger", "panda_rightfinger": "right finger",
    }
    return words.get(name, name)


def obstacle_words(obstacle: str) -> str:
    if obstacle == "observed":
        return "an object in the scene"
    if obstacle.startswith("fixture:"):
        name = obstacle.removeprefix("fixture:")
        return "the " + name.replace("/", " ").split("+")[0].split("-")[0].strip()
    return f"the arm's own {link_words(obstacle)}"


def _link_name(geometry: pin.GeometryObject, model: pin.Model) -> str:
    return model.frames[geometry.parentFrame].name


class CollisionScene:
    """One observed scene around one robot: build per plan, query per configuration."""

    def __init__(
        self,
        robot: RobotModel,
        fixtures: Sequence[Fixture],
        observed_points: npt.ArrayLike | None = None,
        target_points: npt.ArrayLike | None = None,
        *,
        table_height: float | None = None,
        resolution_m: float = OCTREE_RESOLUTION_M,
    ) -> None:
        self.robot = robot
        model = robot.model
        geom = robot.geometry.clone()
        self.arm_geometry = list(range(geom.ngeoms))
        names = [_link_name(g, model) for g in geom.geometryObjects]
        self.link_of = dict(enumerate(names))
        self.obstacle_of: dict[int, str] = {}
        self.fixture_kind: dict[int, str] = {}
        for fixture in fixtures:
            size = np.maximum(fixture.size, 1e-4)
            placement = robot.base_inverse * pin.SE3(np.eye(3), fixture.center)
            gid = geom.addGeometryObject(pin.GeometryObject(f"fixture:{fixture.name}", 0, 0, placement, coal.Box(*size)))
            self.obstacle_of[gid] = f"fixture:{fixture.name}"
            self.fixture_kind[gid] = fixture.kind
        points = self._obstacle_points(observed_points, target_points, table_height, resolution_m)
        self.observed_count = len(points)
        self.observed_id: int | None = None
        if len(points):
            local = (points - robot.base.translation) @ robot.base.rotation
            octree = coal.makeOctree(np.ascontiguousarray(local), float(resolution_m))
            observed_id = int(geom.addGeometryObject(pin.GeometryObject("observed", 0, 0, pin.SE3.Identity(), octree)))
            self.obstacle_of[observed_id] = "observed"
            self.observed_id = observed_id
        self.geometry = geom
        self._pairs: dict[CheckMode, list[tuple[int, int]]] = {}
        gripper = {i for i, n in self.link_of.items() if n in GRIPPER_LINKS}
        fingers = {i for i, n in self.link_of.items() if n in FINGER_LINKS}
        base = {i for i, n in self.link_of.items() if n in BASE_LINKS}
        self_pairs = self._self_collision_pairs(robot, geom)
        for mode in ("free", "near", "held", "reach"):
            pairs: list[tuple[int, int]] = [] if mode == "reach" else list(self_pairs)
            for link in self.arm_geometry:
                for obstacle in self.obstacle_of:
                    if link in base and self.fixture_kind.get(obstacle) == "table":
                        continue
                    if obstacle == self.observed_id and (mode == "reach" or (mode == "held" and link in gripper)):
                        continue
                    if obstacle == self.observed_id and mode == "near" and link in fingers:
                        continue
                    if mode == "reach" and link in fingers:
                        continue
                    pairs.append((link, obstacle))
            self._pairs[mode] = pairs
        for a, b in sorted({pair for pairs in self._pairs.values() for pair in pairs}):
            geom.addCollisionPair(pin.CollisionPair(a, b))
        self.data = pin.GeometryData(geom)
        self._index = {(cp.first, cp.second): k for k, cp in enumerate(geom.collisionPairs)}
        self._active_mode: CheckMode | None = None
        # (from the fixtures, from the observed scene) per mode
        self.margins: dict[CheckMode, tuple[float, float]] = {
            "free": (FREE_MARGIN_M, FREE_MARGIN_M), "near": (0.0, 0.0), "held": (0.0, FREE_MARGIN_M),
            "reach": (REACH_MARGIN_M, 0.0),
        }

    @staticmethod
    def _obstacle_points(
        observed: npt.ArrayLike | None, target: npt.ArrayLike | None, table_height: float | None, resolution: float
    ) -> FloatArray:
        if observed is None:
            return np.zeros((0, 3))
        points = np.asarray(observed, dtype=np.float64).reshape(-1, 3)
        points = points[np.isfinite(points).all(axis=1)]
        if table_height is not None and np.isfinite(table_height):
            points = points[points[:, 2] > table_height + TABLE_SURFACE_BAND_M]
        if not len(points):
            return points
        # One point per occupied cell: the octree holds no more, and the skin test below gets cheap.
        cells = np.unique(np.floor(points / resolution).astype(np.int64), axis=0)
        if table_height is not None and np.isfinite(table_height):
            # The camera sees an object's top and near side only; what lies below a seen surface, down
            # to the table, is taken as solid (objects stand on the table), so a link cannot slip
            # through a one-cell shell between two checked poses.
            floor = int(np.floor((table_height + TABLE_SURFACE_BAND_M) / resolution)) + 1
            columns = [cells]
            for depth in range(1, int(cells[:, 2].max(initial=floor)) - floor + 1):
                below = cells.copy()
                below[:, 2] -= depth
                columns.append(below[below[:, 2] >= floor])
            cells = np.unique(np.vstack(columns), axis=0)
        points = (cells + 0.5) * resolution
        if target is not None:
            skin = np.asarray(target, dtype=np.float64).reshape(-1, 3)
            skin = skin[np.isfinite(skin).all(axis=1)]
            if len(skin):
                distance, _ = cKDTree(skin).query(points, distance_upper_bound=1.5 * resolution)
                points = points[~np.isfinite(distance)]
        return np.asarray(points, dtype=np.float64)

    @staticmethod
    def _self_collision_pairs(robot: RobotModel, geom: pin.GeometryModel) -> list[tuple[int, int]]:
        """Link pairs that can collide: not on neighbouring joints, not touching at the home pose
        with the gripper open (the URDF's meshes of neighbours overlap by design)."""
        model = robot.model
        links = list(range(robot.geometry.ngeoms))
        probe = robot.geometry.clone()
        for i in links:
            for j in links[i + 1:]:
                probe.addCollisionPair(pin.CollisionPair(i, j))
        data = pin.GeometryData(probe)
        full = robot.full_configuration(robot.home)
        pin.computeCollisions(model, robot.data, probe, data, full, False)
        pairs = []
        for k, cp in enumerate(probe.collisionPairs):
            a, b = probe.geometryObjects[cp.first], probe.geometryObjects[cp.second]
            ja, jb = a.parentJoint, b.parentJoint
            if abs(ja - jb) <= 1 or model.parents[ja] == jb or model.parents[jb] == ja:
                continue
            if data.collisionResults[k].isCollision():
                continue
            pairs.append((cp.first, cp.second))
        return pairs

    def _activate(self, mode: CheckMode) -> None:
        if self._active_mode == mode:
            return
        wanted = {self._index[pair] for pair in self._pairs[mode]}
        for k in range(len(self.geometry.collisionPairs)):
            if k in wanted:
                self.data.activateCollisionPair(k)
            else:
                self.data.deactivateCollisionPair(k)
        fixture_margin, observed_margin = self.margins[mode]
        for k, cp in enumerate(self.geometry.collisionPairs):
            obstacle = cp.second
            if obstacle == self.observed_id:
                margin = observed_margin
            elif obstacle in self.fixture_kind:
                margin = fixture_margin
            else:
                margin = 0.0
            self.data.collisionRequests[k].security_margin = margin
        self._active_mode = mode

    def first_collision(self, q: npt.ArrayLike, mode: CheckMode = "free", gripper_width_m: float | None = None) -> Collision | None:
        """The first pair in collision at group configuration ``q``; None when clear."""
        self._activate(mode)
        full = self.robot.full_configuration(q, gripper_width_m)
        if not pin.computeCollisions(self.robot.model, self.robot.data, self.geometry, self.data, full, True):
            return None
        for k, cp in enumerate(self.geometry.collisionPairs):
            if self.data.activeCollisionPairs[k] and self.data.collisionResults[k].isCollision():
                link = self.link_of.get(cp.first, str(cp.first))
                other = self.obstacle_of.get(cp.second) or self.link_of.get(cp.second, str(cp.second))
                return Collision(link, other)
        return Collision("arm", "something")

    def is_clear(self, q: npt.ArrayLike, mode: CheckMode = "free", gripper_width_m: float | None = None) -> bool:
        self._activate(mode)
        full = self.robot.full_configuration(q, gripper_width_m)
        return not pin.computeCollisions(self.robot.model, self.robot.data, self.geometry, self.data, full, True)
