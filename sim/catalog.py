"""The object catalog: every object the sim can place, with ground-truth descriptors.

Each :class:`CatalogEntry` says what an object *is* (category, palette colour, size class, whether
the Panda's 8 cm gripper can hold it) and how the scene builder makes it (a pybullet_data mesh
URDF at a scale, or a procedural box / cylinder / sphere). Mesh sizes were measured with
``getAABB`` at scale 1 in the stated base orientation (``MESH_BASE_DIMS``) and are scaled here;
``tests/unit/test_sim_catalog.py`` re-measures them so the ``dims_m`` and ``graspable`` flags stay true.

This module does not import pybullet: perception and the console can read it freely.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from core.vocabulary import CATEGORIES as CATEGORIES  # the catalog's categories are the vocabulary's

# Palette: RGB in 0..1. Names are the words a user would type.
COLORS: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.10, 0.10),
    "green": (0.10, 0.65, 0.15),
    "blue": (0.10, 0.25, 0.85),
    "yellow": (0.95, 0.85, 0.10),
    "orange": (1.00, 0.50, 0.05),
    "purple": (0.50, 0.15, 0.70),
    "white": (0.95, 0.95, 0.95),
    "black": (0.08, 0.08, 0.08),
    "brown": (0.50, 0.30, 0.12),
    "gray": (0.50, 0.50, 0.50),
    "pink": (1.00, 0.50, 0.70),
}


SIZE_CLASSES: tuple[str, ...] = ("small", "medium", "large")

# Gripper: 8 cm max opening; keep 5 mm clearance to slide the fingers around an object.
GRIPPER_MAX_OPENING_M = 0.08
GRASP_CLEARANCE_M = 0.005
MIN_GRASP_HEIGHT_M = 0.008

# Quaternion (xyzw) of 90 degrees about x: duck and teddy meshes lie on their side otherwise.
_QX90: tuple[float, float, float, float] = (math.sin(math.pi / 4), 0.0, 0.0, math.cos(math.pi / 4))
_QID: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

# Mesh URDFs (relative to pybullet_data), base orientation, and the AABB size (x, y, z) in metres at
# globalScaling=1 in that orientation, measured with pybullet 3.2.7 (includes ~1 mm collision margin).
MESH_ASSETS: dict[str, tuple[str, tuple[float, float, float, float], tuple[float, float, float]]] = {
    "duck": ("duck_vhacd.urdf", _QX90, (0.0907, 0.0660, 0.0854)),
    "teddy bear": ("teddy_vhacd.urdf", _QX90, (0.0841, 0.0707, 0.1012)),
    "mug": ("objects/mug.urdf", _QID, (0.0880, 0.1276, 0.1060)),
    "lego brick": ("lego/lego.urdf", _QID, (0.0340, 0.0340, 0.0250)),
    "jenga block": ("jenga/jenga.urdf", _QID, (0.1500, 0.0500, 0.0300)),
    "cube": ("cube_small.urdf", _QID, (0.0500, 0.0500, 0.0500)),
}


@dataclass(frozen=True)
class CatalogEntry:
    """One placeable object.

    shape: 'mesh' (``urdf`` in pybullet_data at ``scale``, recoloured to the palette colour), 'urdf'
    (``urdf`` loaded as it is, in its own ``material_rgba``: the random object set, see
    ``sim.random_objects``), or a procedural 'box' / 'cylinder' / 'sphere' of ``dims_m``. dims_m: axis-aligned size (x, y, z) in metres in the object's own
    frame after ``base_orientation_xyzw`` (z up), i.e. its size standing on the table at yaw 0.
    graspable: whether the Panda's 8 cm parallel gripper can close on it at all (some horizontal
    width fits the opening with clearance, and it is tall enough for the finger pads).
    material_rgba: the colour the body renders in when it is not the palette colour (random objects;
    ``color`` is then the nearest palette colour). random_id: the random_urdfs id (None for the catalog).
    """

    name: str
    category: str
    color: str
    size_class: str
    graspable: bool
    shape: str
    dims_m: tuple[float, float, float]
    mass_kg: float
    urdf: str | None = None
    scale: float = 1.0
    base_orientation_xyzw: tuple[float, float, float, float] = _QID
    lateral_friction: float = 1.0
    rolling_friction: float = 0.0
    material_rgba: tuple[float, float, float, float] | None = None
    random_id: int | None = None

    @property
    def is_random(self) -> bool:
        """From the random object set (no catalog category), not the catalog."""
        return self.random_id is not None

    @property
    def render_rgba(self) -> tuple[float, float, float, float]:
        """The colour the body is drawn in: ``material_rgba`` when set, else the palette colour."""
        return self.material_rgba if self.material_rgba is not None else self.rgba

    @property
    def rgb(self) -> tuple[float, float, float]:
        """The palette colour of ``color``."""
        return COLORS[self.color]

    @property
    def rgba(self) -> tuple[float, float, float, float]:
        r, g, b = COLORS[self.color]
        return (r, g, b, 1.0)

    @property
    def footprint_radius_m(self) -> float:
        """Radius of the circle that holds the object's footprint at any yaw."""
        return 0.5 * math.hypot(self.dims_m[0], self.dims_m[1])

    @property
    def height_m(self) -> float:
        return self.dims_m[2]

    @property
    def min_width_m(self) -> float:
        """Narrowest horizontal extent: what the fingers must span in the best yaw."""
        return min(self.dims_m[0], self.dims_m[1])

    @property
    def description(self) -> str:
        return f"{self.size_class} {self.color} {self.category}"


def is_graspable(dims_m: tuple[float, float, float]) -> bool:
    """Can an 8 cm parallel gripper close on an object of this size (top-down, best yaw)?"""
    return (
        min(dims_m[0], dims_m[1]) <= GRIPPER_MAX_OPENING_M - GRASP_CLEARANCE_M
        and dims_m[2] >= MIN_GRASP_HEIGHT_M
    )


# AABB sizes at the scales the catalog uses, measured with getAABB (the collision margin does not
# scale, so these are not exactly MESH_ASSETS x scale).
MEASURED_MESH_DIMS: dict[tuple[str, float], tuple[float, float, float]] = {
    ("duck", 0.6): (0.0576, 0.0428, 0.0544),
    ("duck", 0.8): (0.0742, 0.0544, 0.0699),
    ("teddy bear", 0.7): (0.0613, 0.0519, 0.0732),
    ("teddy bear", 0.9): (0.0765, 0.0645, 0.0919),
    ("mug", 0.6): (0.0552, 0.0790, 0.0660),
    ("mug", 1.0): (0.0880, 0.1276, 0.1060),
    ("lego brick", 1.0): (0.0340, 0.0340, 0.0250),
    ("lego brick", 1.6): (0.0532, 0.0532, 0.0388),
    ("jenga block", 0.5): (0.0750, 0.0250, 0.0150),
    ("cube", 0.7): (0.0350, 0.0350, 0.0350),
    ("cube", 1.0): (0.0500, 0.0500, 0.0500),
}


def _mesh(category: str, color: str, size_class: str, scale: float, mass: float, **kw: float) -> CatalogEntry:
    urdf, quat, base = MESH_ASSETS[category]
    dims = MEASURED_MESH_DIMS.get((category, scale), (base[0] * scale, base[1] * scale, base[2] * scale))
    return CatalogEntry(
        name=f"{color}_{category.replace(' ', '_')}_{size_class}",
        category=category,
        color=color,
        size_class=size_class,
        graspable=is_graspable(dims),
        shape="mesh",
        dims_m=dims,
        mass_kg=mass,
        urdf=urdf,
        scale=scale,
        base_orientation_xyzw=quat,
        **kw,  # type: ignore[arg-type]
    )


def _prim(
    category: str,
    shape: str,
    color: str,
    size_class: str,
    dims: tuple[float, float, float],
    mass: float,
    suffix: str = "",
    **kw: float,
) -> CatalogEntry:
    return CatalogEntry(
        name=f"{color}_{category.replace(' ', '_')}_{size_class}{suffix}",
        category=category,
        color=color,
        size_class=size_class,
        graspable=is_graspable(dims),
        shape=shape,
        dims_m=dims,
        mass_kg=mass,
        **kw,  # type: ignore[arg-type]
    )


def _build_catalog() -> tuple[CatalogEntry, ...]:
    out: list[CatalogEntry] = []
    # --- meshes from pybullet_data, recoloured ------------------------------------------------
    for color in ("yellow", "orange", "white", "pink", "green", "blue"):
        out.append(_mesh("duck", color, "small", 0.6, 0.05))
        out.append(_mesh("duck", color, "medium", 0.8, 0.08))
    for color in ("brown", "white", "pink", "gray", "yellow"):
        out.append(_mesh("teddy bear", color, "small", 0.7, 0.06))
        out.append(_mesh("teddy bear", color, "medium", 0.9, 0.09))
    for color in ("red", "blue", "white", "green", "black", "gray"):
        out.append(_mesh("mug", color, "small", 0.6, 0.10))
        out.append(_mesh("mug", color, "large", 1.0, 0.20))
    for color in ("red", "blue", "yellow", "green", "white", "black"):
        out.append(_mesh("lego brick", color, "small", 1.0, 0.03))
        out.append(_mesh("lego brick", color, "medium", 1.6, 0.06))
    for color in ("brown", "red", "yellow", "green", "blue", "white"):
        out.append(_mesh("jenga block", color, "medium", 0.5, 0.03))
    for color in ("red", "green", "blue", "yellow", "orange", "purple", "white", "black"):
        out.append(_mesh("cube", color, "small", 0.7, 0.05))
        out.append(_mesh("cube", color, "medium", 1.0, 0.10))
    for color in ("red", "blue", "green", "orange", "purple", "pink"):
        out.append(_prim("ball", "sphere", color, "small", (0.04, 0.04, 0.04), 0.04, rolling_friction=0.002))
        out.append(_prim("ball", "sphere", color, "medium", (0.06, 0.06, 0.06), 0.06, rolling_friction=0.002))
    # --- procedural primitives -----------------------------------------------------------------
    for color in ("red", "green", "blue", "yellow", "purple", "gray"):
        out.append(_prim("cube", "box", color, "large", (0.09, 0.09, 0.09), 0.25))
    for color in ("red", "green", "blue", "yellow", "white", "pink"):
        out.append(_prim("ball", "sphere", color, "large", (0.10, 0.10, 0.10), 0.15, rolling_friction=0.002))
    for color in ("red", "green", "blue", "yellow", "orange", "purple", "white", "gray"):
        out.append(_prim("cylinder", "cylinder", color, "small", (0.04, 0.04, 0.06), 0.05))
        out.append(_prim("cylinder", "cylinder", color, "medium", (0.06, 0.06, 0.10), 0.10))
    for color in ("red", "blue", "green", "black"):
        out.append(_prim("cylinder", "cylinder", color, "large", (0.10, 0.10, 0.08), 0.20))
    for color in ("red", "green", "blue", "yellow", "orange", "brown", "white", "pink"):
        out.append(_prim("box", "box", color, "small", (0.045, 0.035, 0.03), 0.05))
        out.append(_prim("box", "box", color, "medium", (0.10, 0.06, 0.05), 0.12))
    for color in ("brown", "gray", "blue", "green"):
        out.append(_prim("box", "box", color, "large", (0.12, 0.10, 0.06), 0.25))
    for color in ("white", "black", "red", "blue"):
        out.append(_prim("domino", "box", color, "small", (0.048, 0.024, 0.010), 0.02))
    return tuple(out)


CATALOG: tuple[CatalogEntry, ...] = _build_catalog()

_BY_NAME: dict[str, CatalogEntry] = {e.name: e for e in CATALOG}
if len(_BY_NAME) != len(CATALOG):  # pragma: no cover - a programming error, caught at import
    raise RuntimeError("catalog names are not unique")


def get_entry(name: str) -> CatalogEntry:
    """The entry with this unique name (KeyError if none)."""
    return _BY_NAME[name]


def find_entries(
    category: str | None = None, color: str | None = None, graspable: bool | None = None
) -> list[CatalogEntry]:
    """Entries matching every given filter (None = any), in catalog order."""
    return [
        e
        for e in CATALOG
        if (category is None or e.category == category)
        and (color is None or e.color == color)
        and (graspable is None or e.graspable == graspable)
    ]
