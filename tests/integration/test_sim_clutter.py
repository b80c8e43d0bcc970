"""Clutter scenes (the VGN / GIGA protocol): piles heap and lose their box, packed objects stand apart and
upright, random objects keep to their split, and noisy cameras stay repeatable."""

from __future__ import annotations

import itertools

import numpy as np
import pybullet as p
import pytest

from core.geometry import quat_xyzw_to_matrix
from sim import CameraConfig, SceneSpec, SimWorld
from sim.random_objects import RANDOM_CATEGORY, RANDOM_DEV_IDS, RANDOM_HELDOUT_IDS
from sim.scene import (
    CLUTTER_CENTER_XY,
    CLUTTER_WORKSPACE_M,
    PACKED_MIN_GAP_M,
    REACH_RADIUS,
    TRAY_CENTER_XY,
    TRAY_OUTER_HALF,
    random_ids_for,
)

pytestmark = pytest.mark.slow  # each scene runs up to a few thousand physics steps


def _tilt_deg(world: SimWorld, object_id: int) -> float:
    """Angle between the object's up and its upright (its base orientation, any yaw)."""
    o = world.objects[object_id]
    rel = o.pose[:3, :3] @ quat_xyzw_to_matrix(o.entry.base_orientation_xyzw).T
    return float(np.degrees(np.arccos(np.clip(rel[2, 2], -1.0, 1.0))))


def _gap(world: SimWorld, a: int, b: int, within: float = 0.05) -> float:
    """Closest distance between two objects' collision shapes (negative: interpenetrating)."""
    pts = p.getClosestPoints(world.body_id(a), world.body_id(b), within, physicsClientId=world.client)
    return min((q[8] for q in pts), default=within)


def _rests_on_another(world: SimWorld, object_id: int) -> bool:
    """A contact with another object, above the table, pushing this one up: it lies (partly) on it."""
    bodies = {world.body_id(o.object_id) for o in world.objects}
    body = world.body_id(object_id)
    for c in p.getContactPoints(bodyA=body, physicsClientId=world.client):
        if c[2] in bodies and c[2] != body and c[5][2] > 0.01 and c[7][2] > 0.3:  # normal from B to A
            return True
    return False


def _check_in_workspace_view_and_reach(world: SimWorld) -> None:
    frame = world.render()
    assert frame.segmentation is not None
    seen = set(np.unique(frame.segmentation).tolist())
    for o in world.objects:
        lo, hi = world.object_aabb(o.object_id)
        c = (lo + hi) / 2.0
        assert abs(c[0] - CLUTTER_CENTER_XY[0]) <= CLUTTER_WORKSPACE_M / 2 and abs(c[1] - CLUTTER_CENTER_XY[1]) <= CLUTTER_WORKSPACE_M / 2
        assert REACH_RADIUS[0] <= np.hypot(c[0], c[1]) <= REACH_RADIUS[1]
        d_tray = np.abs(c[:2] - np.array(TRAY_CENTER_XY))
        assert (d_tray > TRAY_OUTER_HALF + 0.05).any()  # clear of the tray
        assert o.object_id in seen, o.entry.name  # in the camera's view
        assert (frame.segmentation == o.object_id).sum() > 30, o.entry.name


def test_pile_heaps_and_the_box_is_removed() -> None:
    on_another, tilts, rounds = 0, [], 6
    for seed in range(rounds):
        with SimWorld(SceneSpec(seed=seed, num_objects=5, kind="pile", object_set="random"), use_egl=False) as w:
            assert 3 <= len(w.objects) <= 5
            # table, tray and robot plus the objects: the box is gone
            assert p.getNumBodies(physicsClientId=w.client) == 3 + len(w.objects)
            assert w._scene is not None and w._scene.stats["attempts"] == 5
            assert all(o.entry.category == RANDOM_CATEGORY and o.entry.random_id in RANDOM_DEV_IDS for o in w.objects)
            _check_in_workspace_view_and_reach(w)
            on_another += any(_rests_on_another(w, o.object_id) for o in w.objects)
            tilts += [_tilt_deg(w, o.object_id) for o in w.objects]
            centres = np.array([w.object_center(o.object_id)[:2] for o in w.objects])
            # heaped: dropped over the workspace's middle third, they stay close together
            assert np.linalg.norm(centres - centres.mean(axis=0), axis=1).max() < 0.12
            for a, b in itertools.combinations(range(len(w.objects)), 2):
                assert _gap(w, a, b) > -0.003  # no object inside another
    assert on_another >= rounds // 2, on_another  # measured: 70 % of rounds have one lying on another
    assert np.median(tilts) > 45.0  # random orientations, not set upright


def test_packed_objects_stand_apart_and_upright() -> None:
    counts, rejected = [], 0
    for seed in range(6):
        with SimWorld(SceneSpec(seed=seed, num_objects=5, kind="packed", object_set="random", random_ids="heldout"), use_egl=False) as w:
            assert w._scene is not None
            stats = w._scene.stats
            assert stats["attempts"] <= 12 and len(w.objects) == stats["attempts"] - stats["rejected"] - stats["removed"]
            counts.append(len(w.objects))
            rejected += stats["rejected"]
            assert all(o.entry.random_id in RANDOM_HELDOUT_IDS for o in w.objects)
            _check_in_workspace_view_and_reach(w)
            for o in w.objects:
                assert _tilt_deg(w, o.object_id) < 5.0, o.entry.name
                lo, _ = w.object_aabb(o.object_id)
                assert lo[2] < 0.01  # on the table, not on another object
            for a, b in itertools.combinations(range(len(w.objects)), 2):
                assert _gap(w, a, b) > PACKED_MIN_GAP_M - 0.001, (seed, a, b)  # apart: nothing touches
    assert rejected > 0  # tight: placements were refused for being too close
    assert min(counts) >= 1 and max(counts) <= 5 and np.mean(counts) >= 3.0


def test_packed_and_pile_with_catalog_objects() -> None:
    with SimWorld(SceneSpec(seed=2, num_objects=5, kind="packed", graspable_only=True), use_egl=False) as w:
        assert w.objects and all(not o.entry.is_random and o.entry.graspable for o in w.objects)
        for o in w.objects:
            if o.entry.category != "teddy bear":  # the teddy sits back about 33 degrees in any scene
                assert _tilt_deg(w, o.object_id) < 5.0, o.entry.name
        for a, b in itertools.combinations(range(len(w.objects)), 2):
            assert _gap(w, a, b) > PACKED_MIN_GAP_M - 0.001
    with SimWorld(SceneSpec(seed=2, num_objects=5, kind="pile", graspable_only=True), use_egl=False) as w:
        assert 3 <= len(w.objects) <= 5 and p.getNumBodies(physicsClientId=w.client) == 3 + len(w.objects)
        _check_in_workspace_view_and_reach(w)


def test_clutter_scenes_are_deterministic() -> None:
    spec = SceneSpec(seed=4, num_objects=5, kind="pile", object_set="random", random_ids="heldout")
    poses = []
    for _ in range(2):
        with SimWorld(spec, use_egl=False) as w:
            poses.append([(o.entry.name, o.entry.scale, o.pose.tobytes()) for o in w.objects])
    assert poses[0] == poses[1]
    with SimWorld(SceneSpec(seed=5, num_objects=5, kind="pile", object_set="random", random_ids="heldout"), use_egl=False) as w:
        assert [(o.entry.name, o.pose.tobytes()) for o in w.objects] != [(n, b) for n, _, b in poses[0]]


def test_random_id_split_is_enforced() -> None:
    for seed in range(300):
        rng = np.random.default_rng(seed)
        dev = random_ids_for(SceneSpec(seed=seed, num_objects=12, object_set="random"), rng, 12)
        held = random_ids_for(SceneSpec(seed=seed, num_objects=12, object_set="random", random_ids="heldout"), rng, 12)
        assert len(set(dev)) == 12 and all(i < 900 and i in RANDOM_DEV_IDS for i in dev)
        assert len(set(held)) == 12 and all(900 <= i <= 999 and i in RANDOM_HELDOUT_IDS for i in held)
    with pytest.raises(ValueError):
        SceneSpec(object_set="random", entries=("random_950",))  # a held-out id in a dev spec
    with pytest.raises(ValueError):
        SceneSpec(object_set="random", random_ids="heldout", entries=("random_012",))
    with pytest.raises(ValueError):
        SceneSpec(entries=("random_012",))  # a random name in a catalog spec
    with pytest.raises(ValueError):
        SceneSpec(object_set="random", entries=("red_cube_small",))
    with pytest.raises(ValueError):
        SceneSpec(kind="heap")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        SceneSpec(random_ids="test")  # type: ignore[arg-type]


@pytest.mark.parametrize("use_egl", [None, False], ids=["egl", "tiny"])
def test_random_objects_in_a_spread_scene_render_in_their_material_colour(use_egl: bool | None) -> None:
    spec = SceneSpec(seed=1, num_objects=6, object_set="random", random_ids="heldout")
    with SimWorld(spec, use_egl=use_egl) as w:
        frame = w.render()
        for o in w.objects:
            e = o.entry
            assert e.is_random and e.random_id in RANDOM_HELDOUT_IDS and e.material_rgba is not None
            assert e.graspable and e.min_width_m <= 0.075
            assert _tilt_deg(w, o.object_id) < 5.0, e.name
            mask = frame.segmentation == o.object_id
            assert mask.sum() > 50, e.name
            mean = frame.rgb[mask].astype(np.float64).mean(axis=0) / 255.0
            base = np.asarray(e.material_rgba[:3])
            shade = float(mean @ base / (base @ base))
            assert 0.5 <= shade <= 1.05 and np.abs(mean - shade * base).max() < 0.06, (e.name, mean, base)
        a, b = (w.objects[0].object_id, w.objects[1].object_id)
        assert _gap(w, a, b) > 0.01  # spread: well apart


def test_noisy_camera_is_repeatable_and_leaves_rgb_alone() -> None:
    spec = SceneSpec(seed=0, num_objects=5, kind="packed", object_set="random")
    clean_w = SimWorld(spec, use_egl=False)
    dex_w = SimWorld(spec, camera=CameraConfig(depth_noise="dex", noise_seed=9), use_egl=False)
    sensor_w = SimWorld(spec, camera=CameraConfig(depth_noise="sensor", noise_seed=9), use_egl=False)
    replay_w = SimWorld(spec, camera=CameraConfig(depth_noise="dex", noise_seed=9), use_egl=False)
    try:
        clean = clean_w.render()
        dex_a, dex_b = dex_w.render(), dex_w.render()
        sensor = sensor_w.render()
        assert clean.meta["depth_noise"] == "none" and dex_a.meta["depth_noise"] == "dex"
        assert sensor.meta["depth_noise"] == "sensor"
        # noise is keyed on the capture count: each capture draws anew, the same seed replays the sequence
        assert not np.array_equal(dex_a.depth, dex_b.depth, equal_nan=True)
        replay_a, replay_b = replay_w.render(), replay_w.render()
        assert np.array_equal(replay_a.depth, dex_a.depth, equal_nan=True)
        assert np.array_equal(replay_b.depth, dex_b.depth, equal_nan=True)
        for f in (dex_a, sensor):
            assert np.array_equal(f.rgb, clean.rgb)
            assert f.segmentation is not None and clean.segmentation is not None
            assert np.array_equal(f.segmentation, clean.segmentation)
            assert not np.array_equal(f.depth, clean.depth, equal_nan=True)
        ratio = dex_a.depth / clean.depth
        assert np.nanmax(np.abs(ratio - 1.0)) < 0.2  # a few percent, and nothing wild
        # sensor: missing pixels sit at depth discontinuities (object outlines, the tray's walls, the robot)
        z = np.where(np.isfinite(clean.depth), clean.depth, 10.0).astype(np.float64)
        step = np.zeros(z.shape, dtype=bool)
        for axis in (0, 1):
            jump = np.abs(np.diff(z, axis=axis)) > 0.01
            lo_side = [slice(None), slice(None)]
            hi_side = [slice(None), slice(None)]
            lo_side[axis], hi_side[axis] = slice(0, -1), slice(1, None)
            step[tuple(lo_side)] |= jump
            step[tuple(hi_side)] |= jump
        grown = step.copy()
        for shift in (-3, -2, -1, 1, 2, 3):
            grown |= np.roll(step, shift, axis=1) | np.roll(step, shift, axis=0)
        missing = np.isnan(sensor.depth) & np.isfinite(clean.depth)
        assert missing.sum() > 100
        assert missing[grown].mean() > 20 * missing[~grown].mean()
        assert missing[~grown].mean() < 0.004  # away from edges, only the 0.2 % random dropout
        twin = SimWorld(spec, camera=CameraConfig(depth_noise="sensor", noise_seed=9), use_egl=False)
        try:
            assert np.array_equal(twin.render().depth, sensor.depth, equal_nan=True)  # same seed, same capture
        finally:
            twin.close()
    finally:
        clean_w.close()
        dex_w.close()
        sensor_w.close()
        replay_w.close()
