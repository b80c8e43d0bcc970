"""Catalog: categories, palette, unique names, and sizes / graspable flags re-measured in pybullet."""

from __future__ import annotations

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
def client() -> int:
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
