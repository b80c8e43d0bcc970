"""The random object set: pybullet_data's ``random_urdfs/000-999``, one-colour procedural blobs.

These are the clutter protocol's unseen objects (VGN / GIGA use YCB and KIT, which are not available
here). The split is fixed and explicit so that a benchmark cannot mix the two by accident:

- :data:`RANDOM_DEV_IDS` (0-899): development and tuning;
- :data:`RANDOM_HELDOUT_IDS` (900-999): every reported number, never used to choose anything.

(:data:`RANDOM_EXCLUDED_IDS`, broken meshes, are in neither.)

A random object has no catalog category (:data:`RANDOM_CATEGORY` = ``"object"``). Its ground truth is its
colour, the palette colour (``sim.catalog.COLORS``) nearest its URDF material rgba in CIELAB (CIE76
delta E; :class:`RandomObjectInfo` also keeps the runner-up and both distances, so a benchmark can skip
objects whose colour name is ambiguous), and its size (``dims_m``, and a size class from its longest side).

Scaling, as the protocol scales its objects into the gripper's range: each object gets a fitting scale
(:attr:`RandomObjectInfo.fit_scale`) that shrinks it until its grasp width (the larger of its narrower
horizontal side and its middle 3D extent, so that a top-down grasp fits whichever face it rests on)
is at most :data:`GRIP_FIT_WIDTH_M` (6.5 cm against the Panda's 8 cm) and its longest side at most
:data:`MAX_EXTENT_M`; specks (some blobs are under 3 cm) are enlarged to :data:`MIN_EXTENT_M`. The scene
then multiplies in the protocol's random factor (pile 0.8-1.0, packed 0.7-0.9). Sizes come from the
mesh vertices (no pybullet here: perception-side tools may read this module), so pybullet's AABB is
about 1 mm larger (its collision margin).
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
import pybullet_data

from core.geometry import quat_xyzw_to_matrix
from sim.catalog import COLORS, GRASP_CLEARANCE_M, GRIPPER_MAX_OPENING_M, CatalogEntry, is_graspable

RandomSplit = Literal["dev", "heldout"]

RANDOM_URDF_COUNT = 1000
RANDOM_HELDOUT_START = 900
RANDOM_EXCLUDED_IDS: frozenset[int] = frozenset({168, 295, 297, 602, 824})
"""Left out of both splits: 168's mesh has only NaN vertices; 295, 297, 602 and 824 are flat sheets (an
extent under :data:`MIN_THICKNESS_M`: nothing to grasp, nothing in depth). ``tests/unit/test_sim_catalog.py``
re-derives this list from the meshes."""
RANDOM_DEV_IDS: tuple[int, ...] = tuple(i for i in range(0, RANDOM_HELDOUT_START) if i not in RANDOM_EXCLUDED_IDS)
RANDOM_HELDOUT_IDS: tuple[int, ...] = tuple(
    i for i in range(RANDOM_HELDOUT_START, RANDOM_URDF_COUNT) if i not in RANDOM_EXCLUDED_IDS
)
RANDOM_SPLITS: dict[str, tuple[int, ...]] = {"dev": RANDOM_DEV_IDS, "heldout": RANDOM_HELDOUT_IDS}
RANDOM_CATEGORY = "object"
RANDOM_NAME_PREFIX = "random_"

GRIP_FIT_WIDTH_M = 0.065
"""Largest grasp width after fitting (at random factor 1.0): 1.5 cm under the 8 cm opening."""
MAX_EXTENT_M = 0.14
MIN_EXTENT_M = 0.03
MIN_THICKNESS_M = 0.003
SIZE_CLASS_LIMITS_M = (0.07, 0.10)
"""Longest side below 7 cm: small; below 10 cm: medium; else large."""

assert GRIP_FIT_WIDTH_M <= GRIPPER_MAX_OPENING_M - GRASP_CLEARANCE_M

FloatArray = npt.NDArray[np.float64]


def split_ids(split: RandomSplit) -> tuple[int, ...]:
    """The random ids of a split ('dev' 0-899, 'heldout' 900-999)."""
    try:
        return RANDOM_SPLITS[split]
    except KeyError:
        raise ValueError(f"unknown random split {split!r}; expected one of {sorted(RANDOM_SPLITS)}") from None


def split_of(random_id: int) -> RandomSplit:
    """Which split a random id belongs to."""
    if not 0 <= random_id < RANDOM_URDF_COUNT:
        raise ValueError(f"random id {random_id} is outside 0-{RANDOM_URDF_COUNT - 1}")
    return "heldout" if random_id >= RANDOM_HELDOUT_START else "dev"


def random_urdf_relative(random_id: int) -> str:
    """The URDF's path relative to pybullet_data."""
    split_of(random_id)
    return f"random_urdfs/{random_id:03d}/{random_id:03d}.urdf"


def random_name(random_id: int) -> str:
    return f"{RANDOM_NAME_PREFIX}{random_id:03d}"


def parse_random_name(name: str) -> int | None:
    """The random id in a name like ``random_042`` (None for catalog names)."""
    m = re.fullmatch(rf"{RANDOM_NAME_PREFIX}(\d{{1,3}})", name)
    return int(m.group(1)) if m else None


# ------------------------------------------------------------------------------------------ colour
def srgb_to_lab(rgb: npt.ArrayLike) -> FloatArray:
    """CIELAB (D65) of sRGB colours in [0, 1], shape (..., 3)."""
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = linear @ m.T / np.array([0.95047, 1.0, 1.08883])
    d = 6.0 / 29.0
    f = np.where(xyz > d**3, np.cbrt(xyz), xyz / (3 * d * d) + 4.0 / 29.0)
    return np.stack([116.0 * f[..., 1] - 16.0, 500.0 * (f[..., 0] - f[..., 1]), 200.0 * (f[..., 1] - f[..., 2])], axis=-1)


_PALETTE_NAMES: tuple[str, ...] = tuple(COLORS)
_PALETTE_LAB: FloatArray = srgb_to_lab(np.array([COLORS[n] for n in _PALETTE_NAMES]))


def nearest_palette_color(rgb: npt.ArrayLike) -> tuple[str, float, str, float]:
    """(nearest palette colour, its delta E, runner-up colour, its delta E) of one sRGB colour in [0, 1]."""
    d = np.linalg.norm(_PALETTE_LAB - srgb_to_lab(np.asarray(rgb, dtype=np.float64)[:3]), axis=1)
    first, second = (int(i) for i in np.argsort(d, kind="stable")[:2])
    return _PALETTE_NAMES[first], float(d[first]), _PALETTE_NAMES[second], float(d[second])


# ------------------------------------------------------------------------------------------ geometry
def _obj_vertices(path: Path) -> FloatArray:
    rows = [line.split()[1:4] for line in path.read_text(errors="replace").splitlines() if line.startswith("v ")]
    return np.asarray(rows, dtype=np.float64).reshape(-1, 3)


def min_yaw_width(xy: npt.ArrayLike, steps: int = 360) -> float:
    """Narrowest width of a 2D point set over directions in [0, pi) (``steps`` samples)."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    theta = np.linspace(0.0, math.pi, steps, endpoint=False)
    proj = pts @ np.stack([np.cos(theta), np.sin(theta)])
    return float((proj.max(axis=0) - proj.min(axis=0)).min())


@dataclass(frozen=True)
class RandomObjectInfo:
    """What one random URDF is, at globalScaling 1 (``extents_m``) and after fitting (``fit_scale``)."""

    random_id: int
    urdf: str
    rgba: tuple[float, float, float, float]
    color: str
    color_delta_e: float
    runner_up_color: str
    runner_up_delta_e: float
    extents_m: tuple[float, float, float]
    min_yaw_width_m: float
    mass_kg: float
    lateral_friction: float
    rolling_friction: float
    fit_scale: float

    @property
    def split(self) -> RandomSplit:
        return split_of(self.random_id)

    @property
    def grasp_width_m(self) -> float:
        """The width fitted into the gripper: the larger of the narrower horizontal side (upright) and the
        middle 3D extent (whichever face it rests on, some horizontal side is at most this)."""
        x, y, _ = self.extents_m
        return max(min(x, y), sorted(self.extents_m)[1])

    @property
    def color_margin(self) -> float:
        """How much nearer the named colour is than the runner-up (delta E): small means ambiguous."""
        return self.runner_up_delta_e - self.color_delta_e


def _float_attr(root: ET.Element, path: str, attr: str, default: float) -> float:
    el = root.find(path)
    return float(el.attrib[attr]) if el is not None and attr in el.attrib else default


def _urdf_root(random_id: int) -> tuple[Path, ET.Element]:
    path = Path(pybullet_data.getDataPath()) / random_urdf_relative(random_id)
    return path, ET.parse(path).getroot()


@cache
def random_object_vertices(random_id: int) -> FloatArray:
    """The collision mesh's vertices (metres, body frame) at globalScaling 1; read-only (cached)."""
    path, root = _urdf_root(random_id)
    mesh = root.find(".//collision/geometry/mesh")
    if mesh is None:
        raise ValueError(f"{random_urdf_relative(random_id)} has no collision mesh")
    scale = np.array([float(v) for v in mesh.attrib.get("scale", "1 1 1").split()])
    verts = _obj_vertices(path.parent / mesh.attrib["filename"]) * scale
    if verts.size == 0 or not np.isfinite(verts).all():
        raise ValueError(f"{random_urdf_relative(random_id)} has a broken mesh (no or non-finite vertices)")
    verts.flags.writeable = False
    return verts


@cache
def random_object_info(random_id: int) -> RandomObjectInfo:
    """Parse and measure one random URDF (cached)."""
    rel = random_urdf_relative(random_id)
    _, root = _urdf_root(random_id)
    verts = random_object_vertices(random_id)
    rgba_el = root.find(".//visual/material/color")
    rgba_t = tuple(float(v) for v in rgba_el.attrib["rgba"].split()) if rgba_el is not None else (0.5, 0.5, 0.5, 1.0)
    rgba = (rgba_t[0], rgba_t[1], rgba_t[2], rgba_t[3] if len(rgba_t) > 3 else 1.0)
    extents = verts.max(axis=0) - verts.min(axis=0)
    ext = (float(extents[0]), float(extents[1]), float(extents[2]))
    color, d1, runner, d2 = nearest_palette_color(rgba[:3])
    info = RandomObjectInfo(
        random_id=random_id,
        urdf=rel,
        rgba=rgba,
        color=color,
        color_delta_e=d1,
        runner_up_color=runner,
        runner_up_delta_e=d2,
        extents_m=ext,
        min_yaw_width_m=min_yaw_width(verts[:, :2]),
        mass_kg=_float_attr(root, ".//inertial/mass", "value", 0.1),
        lateral_friction=_float_attr(root, ".//contact/lateral_friction", "value", 1.0),
        rolling_friction=_float_attr(root, ".//contact/rolling_friction", "value", 0.0),
        fit_scale=1.0,
    )
    return _with_fit_scale(info)


def _with_fit_scale(info: RandomObjectInfo) -> RandomObjectInfo:
    longest = max(info.extents_m)
    s = min(1.0, GRIP_FIT_WIDTH_M / info.grasp_width_m, MAX_EXTENT_M / longest)
    if longest * s < MIN_EXTENT_M:  # a speck: enlarge, but never past the grip width
        s = min(MIN_EXTENT_M / longest, GRIP_FIT_WIDTH_M / info.grasp_width_m)
    return RandomObjectInfo(**{**info.__dict__, "fit_scale": float(s)})


def size_class_for(dims_m: tuple[float, float, float]) -> str:
    longest = max(dims_m)
    if longest < SIZE_CLASS_LIMITS_M[0]:
        return "small"
    return "medium" if longest < SIZE_CLASS_LIMITS_M[1] else "large"


def random_entry(
    random_id: int,
    factor: float = 1.0,
    base_orientation_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0),
) -> CatalogEntry:
    """A :class:`CatalogEntry` for one random object at ``fit_scale * factor`` (the protocol's random
    factor), standing in ``base_orientation_xyzw`` (``dims_m`` is measured in it, and the scale shrinks
    further if its narrower side there exceeds the fit width; the scene passes the object's rest pose, see
    ``sim.scene.random_rest_orientation``). shape ``'urdf'``: loaded as it is, in
    its own material colour (``material_rgba``); ``color`` is the nearest palette colour, ``category`` is
    :data:`RANDOM_CATEGORY`."""
    info = random_object_info(random_id)
    verts = random_object_vertices(random_id) @ quat_xyzw_to_matrix(base_orientation_xyzw).T
    unit = verts.max(axis=0) - verts.min(axis=0)
    # A rest pose that is not axis-aligned can stand wider than the fit assumed: fit that width too.
    fit = min(info.fit_scale, GRIP_FIT_WIDTH_M / max(float(min(unit[0], unit[1])), 1e-6))
    scale = fit * float(factor)
    dims = (float(unit[0] * scale), float(unit[1] * scale), float(unit[2] * scale))
    return CatalogEntry(
        name=random_name(random_id),
        category=RANDOM_CATEGORY,
        color=info.color,
        size_class=size_class_for(dims),
        graspable=is_graspable(dims),
        shape="urdf",
        dims_m=dims,
        mass_kg=info.mass_kg,
        urdf=info.urdf,
        scale=scale,
        lateral_friction=info.lateral_friction,
        rolling_friction=info.rolling_friction,
        base_orientation_xyzw=tuple(float(v) for v in base_orientation_xyzw),  # type: ignore[arg-type]
        material_rgba=info.rgba,
        random_id=random_id,
    )
