"""Catalog: categories, palette, unique names, and sizes / graspable flags re-measured in pybullet."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
import pytest

from sim import CATALOG, CATEGORIES, COLORS, find_entries
from sim.catalog import MESH_ASSETS, is_graspable

REQUIRED_CATEGORIES = {"mug", "duck", "teddy bear", "cube", "lego brick", "jenga block", "domino", "ball", "cylinder", "box"}
REQUIRED_COLORS = {"red", "green", "blue", "yellow", "orange", "purple", "white", "black", "brown", "gray", "pink"}


def test_categories_colours_and_size() -> None:
    assert set(CATEGORIES) == REQUIRED_CATEGORIES
    assert set(COLORS) == REQUIRED_COLORS
    assert {e.category for e in CATALOG} == REQUIRED_CATEGORIES
    assert {e.color for e in CATALOG} == REQUIRED_COLORS
    assert len(CATALOG) > 80
    assert len({e.name for e in CATALOG}) == len(CATALOG)
    for e in CATALOG:
        assert e.size_class in ("small", "medium", "large")
        assert all(0.0 <= c <= 1.0 for c in COLORS[e.color])
        assert 0.008 <= max(e.dims_m) <= 0.13, e.name  # tabletop sized
        assert e.mass_kg > 0


def test_find_entries_filters() -> None:
    reds = find_entries(color="red")
    assert reds and all(e.color == "red" for e in reds)
    ducks = find_entries(category="duck", graspable=True)
    assert ducks and all(e.category == "duck" and e.graspable for e in ducks)
    assert find_entries(category="box", color="red", graspable=True)[0].name == "red_box_small"
    assert find_entries() == list(CATALOG)


def test_graspable_flags_follow_size() -> None:
    for e in CATALOG:
        assert e.graspable == is_graspable(e.dims_m), e.name
        if e.min_width_m > 0.08:
            assert not e.graspable, e.name
    assert not any(e.graspable for e in find_entries(category="box") if e.size_class == "large")
    assert not any(e.graspable for e in find_entries(category="mug") if e.size_class == "large")
    assert all(e.graspable for e in find_entries(category="cube") if e.size_class == "small")


@pytest.fixture(scope="module")
def client() -> Iterator[int]:
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(physicsClientId=c)


def test_mesh_sizes_match_pybullet_aabb(client: int) -> None:
    """dims_m of every mesh entry equals the AABB pybullet reports at that scale (3 mm)."""
    data = Path(pybullet_data.getDataPath())
    checked = set()
    for e in CATALOG:
        if e.shape != "mesh" or (e.urdf, e.scale) in checked:
            continue
        checked.add((e.urdf, e.scale))
        assert e.urdf is not None and (data / e.urdf).exists(), e.urdf
        body = p.loadURDF(str(data / e.urdf), [0, 0, 1], list(e.base_orientation_xyzw), globalScaling=e.scale, physicsClientId=client)
        lo, hi = p.getAABB(body, -1, physicsClientId=client)
        p.removeBody(body, physicsClientId=client)
        np.testing.assert_allclose(np.array(hi) - np.array(lo), e.dims_m, atol=0.0015, err_msg=e.name)
    assert {u for u, _ in checked} == {v[0] for v in MESH_ASSETS.values()}


# --------------------------------------------------------------------------- the random object set
from sim.catalog import GRIPPER_MAX_OPENING_M  # noqa: E402
from sim.random_objects import (  # noqa: E402
    GRIP_FIT_WIDTH_M,
    MAX_EXTENT_M,
    MIN_THICKNESS_M,
    RANDOM_CATEGORY,
    RANDOM_DEV_IDS,
    RANDOM_EXCLUDED_IDS,
    RANDOM_HELDOUT_IDS,
    nearest_palette_color,
    parse_random_name,
    random_entry,
    random_object_info,
    random_object_vertices,
    split_of,
    srgb_to_lab,
)


def test_random_split_is_disjoint_and_by_id_range() -> None:
    assert set(RANDOM_DEV_IDS).isdisjoint(RANDOM_HELDOUT_IDS)
    assert set(RANDOM_DEV_IDS) | set(RANDOM_HELDOUT_IDS) | RANDOM_EXCLUDED_IDS == set(range(1000))
    assert max(RANDOM_DEV_IDS) < 900 <= min(RANDOM_HELDOUT_IDS) and max(RANDOM_HELDOUT_IDS) == 999
    assert split_of(899) == "dev" and split_of(900) == "heldout"
    with pytest.raises(ValueError):
        split_of(1000)
    assert parse_random_name("random_042") == 42 and parse_random_name("red_cube_small") is None


def test_excluded_random_ids_are_exactly_the_broken_and_flat_meshes() -> None:
    bad = set()
    for i in range(1000):
        try:
            verts = random_object_vertices(i)
        except ValueError:
            bad.add(i)
            continue
        if (verts.max(axis=0) - verts.min(axis=0)).min() < MIN_THICKNESS_M:
            bad.add(i)
    assert bad == RANDOM_EXCLUDED_IDS
    with pytest.raises(ValueError):
        random_object_info(168)


def test_scaled_random_objects_fit_the_gripper() -> None:
    for i in RANDOM_DEV_IDS + RANDOM_HELDOUT_IDS:
        info = random_object_info(i)
        e = random_entry(i, 1.0)
        assert e.scale == info.fit_scale
        assert info.grasp_width_m * e.scale <= GRIP_FIT_WIDTH_M + 1e-9, e.name
        assert max(e.dims_m) <= MAX_EXTENT_M + 1e-9, e.name
        assert e.min_width_m <= GRIPPER_MAX_OPENING_M - 0.015 + 1e-9, e.name  # 1.5 cm to spare at factor 1
        assert e.graspable, e.name
        # the protocol's factors only shrink it further
        assert random_entry(i, 0.7).min_width_m < e.min_width_m


def test_random_entry_ground_truth() -> None:
    e = random_entry(0)
    assert e.name == "random_000" and e.category == RANDOM_CATEGORY and e.is_random and e.random_id == 0
    assert e.shape == "urdf" and e.urdf == "random_urdfs/000/000.urdf"
    assert e.material_rgba == (0.04, 0.07, 0.91, 1.0) and e.render_rgba == e.material_rgba
    assert e.color == "blue" and e.rgba == (*COLORS["blue"], 1.0)  # rgba stays the palette's colour
    assert random_entry(9).color == "red"
    assert e.size_class in ("small", "medium", "large") and e.description.endswith("blue object")
    catalog = find_entries(color="red")[0]
    assert not catalog.is_random and catalog.render_rgba == catalog.rgba


def test_random_colours_are_the_nearest_palette_colour_in_lab() -> None:
    names = list(COLORS)
    lab = srgb_to_lab(np.array([COLORS[n] for n in names]))
    for n in names:  # every palette colour names itself
        assert nearest_palette_color(COLORS[n])[0] == n
    for i in RANDOM_HELDOUT_IDS:
        info = random_object_info(i)
        d = np.linalg.norm(lab - srgb_to_lab(np.array(info.rgba[:3])), axis=1)
        assert info.color == names[int(np.argmin(d))]
        assert info.color_delta_e <= info.runner_up_delta_e
    np.testing.assert_allclose(srgb_to_lab(np.array([1.0, 1.0, 1.0])), [100.0, 0.0, 0.0], atol=0.05)


def test_random_sizes_match_pybullet_aabb(client: int) -> None:
    """dims_m from the mesh vertices equals pybullet's AABB at that scale, less the AABB's padding: 3 mm a
    side for these convex-hull compounds whatever the scale (at rest the lowest vertex is 1 mm up: the
    collision margin proper)."""
    data = Path(pybullet_data.getDataPath())
    for i in (0, 3, 110, 350, 479, 905, 950, 999):
        e = random_entry(i, 0.8)
        assert e.urdf is not None
        body = p.loadURDF(str(data / e.urdf), [0, 0, 1], globalScaling=e.scale, physicsClientId=client)
        lo, hi = p.getAABB(body, -1, physicsClientId=client)
        p.removeBody(body, physicsClientId=client)
        np.testing.assert_allclose(np.array(hi) - np.array(lo) - 0.006, e.dims_m, atol=0.0015, err_msg=e.name)
