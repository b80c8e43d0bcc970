"""Scenes and camera: determinism, no overlap, segmentation ids, depth back-projection."""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import pytest

from core.geometry import transform_points
from sim import CameraConfig, SceneSpec, SimWorld
from sim.scene import TRAY_CENTER_XY, TRAY_OUTER_HALF, choose_entries, sample_layout


def test_same_seed_bitwise_same_render_egl_or_default() -> None:
    """Two worlds built one after the other (each may hold EGL) render the same bytes."""
    frames = []
    for _ in range(2):
        w = SimWorld(SceneSpec(seed=3, num_objects=6))
        try:
            frames.append((w.render(), w.render(), w.use_egl))
        finally:
            w.close()
    (a1, a2, egl_a), (b1, b2, egl_b) = frames
    assert egl_a == egl_b
    for f in (a2, b1, b2):
        assert f.depth.tobytes() == a1.depth.tobytes()
        assert f.segmentation.tobytes() == a1.segmentation.tobytes()
        if egl_a:
            # llvmpipe's EGL rasteriser is not always bitwise repeatable after other GL contexts
            # lived in the process (seen: a handful of pixels off by 1 in the full suite).
            diff = np.abs(f.rgb.astype(np.int16) - a1.rgb.astype(np.int16))
            assert (diff.max(axis=-1) > 0).mean() < 1e-3 and diff.max() <= 8
        else:
            assert f.rgb.tobytes() == a1.rgb.tobytes()


# Compound (VHACD) meshes: pybullet's AABB of a yawed compound is the union of its children's
# world AABBs, so it is loose by up to ~2 cm; exact-height checks skip them.
LOOSE_AABB = {"duck", "teddy bear", "mug"}


@pytest.fixture(scope="module")
def world() -> Iterator[SimWorld]:
    w = SimWorld(SceneSpec(seed=0, num_objects=8))
    yield w
    w.close()


def test_same_seed_same_scene_and_render(world: SimWorld) -> None:
    a = world.render()
    other = SimWorld(SceneSpec(seed=0, num_objects=8), use_egl=world.use_egl and None)
    assert other.use_egl is False  # the fixture world holds EGL; this one falls back
    first = SimWorld(SceneSpec(seed=0, num_objects=8), use_egl=False)
    try:
        a = first.render()
        b = other.render()
        assert [o.entry.name for o in other.objects] == [o.entry.name for o in world.objects]
        for oa, ob in zip(world.objects, other.objects, strict=True):
            assert np.array_equal(oa.pose, ob.pose)
        assert a.rgb.tobytes() == b.rgb.tobytes()
        assert a.depth.tobytes() == b.depth.tobytes()
        assert a.segmentation is not None and b.segmentation is not None
        assert a.segmentation.tobytes() == b.segmentation.tobytes()
    finally:
        other.close()
        first.close()
    assert world.render().rgb.tobytes() == world.render().rgb.tobytes()
    diff = SimWorld(SceneSpec(seed=1, num_objects=8))
    try:
        c = diff.render()
        assert [o.entry.name for o in diff.objects] != [o.entry.name for o in world.objects]
        assert c.rgb.tobytes() != a.rgb.tobytes()
    finally:
        diff.close()


def test_frame_contract(world: SimWorld) -> None:
    f = world.render()
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    assert f.segmentation is not None and f.segmentation.dtype == np.int32
    assert f.meta["renderer"] in ("egl", "tiny")
    assert f.intrinsics.width == 640 and f.intrinsics.height == 480
    assert np.allclose(f.cam_to_world[:3, 3], world.camera.eye)
    valid = f.depth[np.isfinite(f.depth)]
    assert valid.min() > world.camera.near and valid.max() < world.camera.far
    assert np.isnan(f.depth[f.segmentation == -1]).any()  # background -> NaN


def test_layouts_do_not_overlap() -> None:
    for seed in range(20):
        spec = SceneSpec(seed=seed, num_objects=10)
        rng = np.random.default_rng(seed)
        entries = choose_entries(spec, rng)
        layout = sample_layout(entries, rng)
        assert len({(e.category, e.color) for e in entries}) == len(entries)
        for (e1, (x1, y1, _)), (e2, (x2, y2, _)) in itertools.combinations(zip(entries, layout, strict=True), 2):
            assert np.hypot(x1 - x2, y1 - y2) > e1.footprint_radius_m + e2.footprint_radius_m
        for e, (x, y, _) in zip(entries, layout, strict=True):
            assert 0.35 <= np.hypot(x, y) <= 0.68
            d = np.abs(np.array([x, y]) - np.array(TRAY_CENTER_XY))
            assert not (d[0] < TRAY_OUTER_HALF + e.footprint_radius_m and d[1] < TRAY_OUTER_HALF + e.footprint_radius_m)


def test_settled_objects_stay_apart_and_on_table(world: SimWorld) -> None:
    boxes = [world.object_aabb(o.object_id) for o in world.objects]
    tight = [o.entry.category not in LOOSE_AABB for o in world.objects]
    for (lo1, hi1), (lo2, hi2) in itertools.combinations(boxes, 2):
        overlap = np.all(np.minimum(hi1, hi2) - np.maximum(lo1, lo2) > 0.002)
        assert not overlap
    for (lo, _), is_tight in zip(boxes, tight, strict=True):
        assert -0.03 < lo[2] < 0.01  # resting on the table (z = 0)
        if is_tight:
            assert lo[2] > -0.005


def test_segmentation_ids_are_scene_object_ids(world: SimWorld) -> None:
    f = world.render()
    assert f.segmentation is not None
    ids = set(np.unique(f.segmentation).tolist())
    assert ids == {-1} | {o.object_id for o in world.objects}
    for o in world.objects:
        assert (f.segmentation == o.object_id).sum() > 50, o.entry.name


def test_depth_back_projection_lands_on_objects(world: SimWorld) -> None:
    """Pins the conventions: pixel grid, intrinsics, OpenCV cam_to_world, metric depth."""
    f = world.render()
    k = f.intrinsics
    v, u = np.nonzero(np.isfinite(f.depth))
    z = f.depth[v, u].astype(np.float64)
    cam = np.stack([(u - k.cx) * z / k.fx, (v - k.cy) * z / k.fy, z], axis=1)
    pts = transform_points(f.cam_to_world, cam)
    assert f.segmentation is not None
    seg = f.segmentation[v, u]
    for o in world.objects:
        lo, hi = world.object_aabb(o.object_id)
        mine = pts[seg == o.object_id]
        inside = np.all((mine >= lo - 0.01) & (mine <= hi + 0.01), axis=1)
        assert inside.mean() > 0.97, (o.entry.name, inside.mean())
        if o.entry.category not in LOOSE_AABB:
            assert abs(mine[:, 2].max() - hi[2]) < 0.01, o.entry.name  # its top is seen at its true height
        centre = (lo + hi) / 2.0
        assert np.linalg.norm(np.median(mine[:, :2], axis=0) - centre[:2]) < 0.02 + 0.25 * o.entry.footprint_radius_m
    table = pts[seg == -1]
    assert np.median(np.abs(table[:, 2])) < 0.005  # most non-object pixels are the table at z = 0


def test_camera_sees_tray_and_tiny_renderer_fallback() -> None:
    w = SimWorld(SceneSpec(seed=0, num_objects=8), use_egl=False)
    try:
        f = w.render()
        assert f.meta["renderer"] == "tiny" and f.segmentation is not None
        assert set(np.unique(f.segmentation).tolist()) == {-1} | {o.object_id for o in w.objects}
        # the tray centre projects inside the image
        c = np.linalg.inv(f.cam_to_world) @ np.append(w.tray_center, 1.0)
        u = f.intrinsics.fx * c[0] / c[2] + f.intrinsics.cx
        v = f.intrinsics.fy * c[1] / c[2] + f.intrinsics.cy
        assert 0 < u < 640 and 0 < v < 480
    finally:
        w.close()


def test_custom_camera_and_explicit_entries() -> None:
    cam = CameraConfig(width=320, height=240)
    w = SimWorld(SceneSpec(entries=("red_cube_small", "yellow_duck_small")), camera=cam)
    try:
        assert [o.entry.name for o in w.objects] == ["red_cube_small", "yellow_duck_small"]
        f = w.render()
        assert f.rgb.shape == (240, 320, 3)
    finally:
        w.close()


def _rendered_colours(category: str, use_egl: bool | None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(colour, mean rendered rgb in the object's mask, catalog rgb) for every non-black colour of a category."""
    from sim import find_entries

    by_colour = {}
    for e in sorted(find_entries(category=category), key=lambda e: e.name):
        if e.color != "black":
            by_colour.setdefault(e.color, e)
    entries = list(by_colour.values())
    world = SimWorld(SceneSpec(seed=3, num_objects=len(entries), entries=tuple(e.name for e in entries)), use_egl=use_egl)
    try:
        frame = world.render()
        out = []
        for obj in world.objects:
            mask = frame.segmentation == obj.object_id
            assert mask.sum() > 50, (obj.entry.name, int(mask.sum()))
            mean = frame.rgb[mask].astype(np.float64).mean(axis=0) / 255.0
            out.append((obj.entry.color, mean, np.asarray(obj.entry.rgba[:3])))
        return out
    finally:
        world.close()


@pytest.mark.parametrize(
    "category", ["mug", "duck", "teddy bear", "lego brick", "jenga block", "domino", "cube", "ball", "cylinder", "box"]
)
@pytest.mark.parametrize("use_egl", [None, False], ids=["egl", "tiny"])
def test_objects_render_in_their_catalog_colour(category: str, use_egl: bool | None) -> None:
    # Lit and shaded, so darker than the palette, but the hue must be the palette's: the rendered mean
    # is the catalog rgb times one shade factor. (The duck and jenga textures once multiplied in and
    # turned a blue duck olive.)
    for colour, mean, base in _rendered_colours(category, use_egl):
        shade = float(mean @ base / (base @ base))
        assert 0.6 <= shade <= 1.05, (category, colour, mean, base)
        assert np.abs(mean - shade * base).max() < 0.05, (category, colour, mean, base)


def test_untextured_copy_keeps_geometry_and_drops_materials() -> None:
    import xml.etree.ElementTree as ET
    from pathlib import Path

    import pybullet_data

    from sim._untextured import untextured_urdf

    copy = untextured_urdf("duck_vhacd.urdf")
    root = ET.parse(copy).getroot()
    visual_mesh, collision_mesh = root.find(".//visual//mesh"), root.find(".//collision//mesh")
    assert visual_mesh is not None and collision_mesh is not None
    visual = Path(visual_mesh.attrib["filename"])
    collision = Path(collision_mesh.attrib["filename"])
    assert collision == (Path(pybullet_data.getDataPath()) / "duck_vhacd.obj").resolve()
    text = visual.read_text()
    original = (Path(pybullet_data.getDataPath()) / "duck.obj").read_text()
    assert "mtllib" in original and "mtllib" not in text and "usemtl" not in text
    assert text.count("\nv ") == original.count("\nv ") and text.count("\nf ") == original.count("\nf ")
    assert untextured_urdf("duck_vhacd.urdf") == copy  # written once, then reused
    with pytest.raises(FileNotFoundError):
        untextured_urdf("no_such_object.urdf")


def test_row_aligned_copy_resamples_the_tray_texture_to_whole_words() -> None:
    """The tray's texture has rows of 2559 bytes, which the EGL plugin reads as 2560 (past its buffer's
    end: a crash now and then); the copy's texture rows fill whole 4-byte words."""
    import xml.etree.ElementTree as ET
    from pathlib import Path

    import cv2
    import pybullet_data

    from sim._untextured import row_aligned_urdf, row_aligned_width

    assert [row_aligned_width(w, c) for w, c in ((853, 3), (852, 3), (853, 4), (7, 1), (1, 3))] == [852, 852, 853, 4, 1]
    data = Path(pybullet_data.getDataPath())
    original = cv2.imread(str(data / "tray" / "tray.jpg"), cv2.IMREAD_UNCHANGED)
    assert original is not None and (original.shape[1] * original.shape[2]) % 4 != 0  # what the copy is for

    copy = row_aligned_urdf("tray/traybox.urdf")
    assert row_aligned_urdf("tray/traybox.urdf") == copy  # written once, then reused
    root = ET.parse(copy).getroot()
    visual_mesh = root.find(".//visual//mesh")
    assert visual_mesh is not None and visual_mesh.attrib["scale"] == "0.5 0.5 0.5"
    obj = Path(visual_mesh.attrib["filename"])
    obj_text = obj.read_text()
    source_text = (data / "tray" / "tray_textured.obj").read_text()
    assert obj_text.count("\nv ") == source_text.count("\nv ") and obj_text.count("\nvt ") == source_text.count("\nvt ")
    libraries = [line.split(maxsplit=1)[1].strip() for line in obj_text.splitlines() if line.startswith("mtllib")]
    assert libraries and all("/" not in name and (obj.parent / name).is_file() for name in libraries)
    textures = [
        line.split(maxsplit=1)[1].strip()
        for name in libraries
        for line in (obj.parent / name).read_text().splitlines()
        if line.startswith("map_")
    ]
    assert textures
    for name in textures:
        assert "/" not in name  # found beside the .mtl, by name
        image = cv2.imread(str(obj.parent / name), cv2.IMREAD_UNCHANGED)
        assert image is not None and image.shape[0] == original.shape[0]
        assert (image.shape[1] * image.shape[2]) % 4 == 0 and image.shape[1] == 852
        # The same picture, resampled by under a pixel across: rows compared at the aligned width.
        expected = cv2.resize(original, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_AREA)
        assert np.abs(image.astype(int) - expected.astype(int)).max() <= 1

    import pybullet as p

    from sim.scene import build_scene

    client = p.connect(p.DIRECT)
    try:
        built = build_scene(client, SceneSpec(seed=0, num_objects=2))
        shapes = p.getVisualShapeData(built.tray_body, physicsClientId=client)
        assert [Path(shape[4].decode()) for shape in shapes] == [obj]  # the scene loads the copy
    finally:
        p.disconnect(physicsClientId=client)


def test_spread_draw_is_pinned() -> None:
    """The spread scenes of the existing seeds (what every benchmark, model card and recording used) must
    not move when scene kinds or object sets are added: the draw for two seeds, pinned."""
    cases = {
        (0, 6, False): (
            ["green_mug_large", "black_domino_small", "red_cube_small", "red_ball_small", "red_cylinder_large", "black_lego_brick_small"],
            [(0.542654, 0.121468, 0.274104), (0.370262, 0.209698, 0.260509)],
        ),
        (3, 4, True): (
            ["red_mug_small", "green_box_medium", "white_cube_small", "pink_teddy_bear_medium"],
            [(0.363896, 0.124821, -2.42737), (0.456491, -0.018951, -0.435877)],
        ),
    }
    for (seed, n, graspable), (names, first_two) in cases.items():
        spec = SceneSpec(seed=seed, num_objects=n, graspable_only=graspable)
        assert spec.kind == "spread" and spec.object_set == "catalog"
        rng = np.random.default_rng(seed)
        entries = choose_entries(spec, rng)
        layout = sample_layout(entries, rng)
        assert [e.name for e in entries] == names
        np.testing.assert_allclose(layout[:2], first_two, atol=1e-6)


def test_noise_free_frames_say_so(world: SimWorld) -> None:
    f = world.render()
    assert f.meta["depth_noise"] == "none" and "depth_noise_key" not in f.meta


def test_preview_is_the_same_view_smaller_and_leaves_the_noise_sequence_alone() -> None:
    spec = SceneSpec(seed=4, num_objects=4)
    noisy = CameraConfig(depth_noise="dex", noise_seed=3)
    with_previews = SimWorld(spec, camera=noisy, use_egl=False)
    without = SimWorld(spec, camera=noisy, use_egl=False)
    try:
        full = with_previews.capture()
        preview = with_previews.capture_preview(0.5)
        assert preview.rgb.shape == (full.rgb.shape[0] // 2, full.rgb.shape[1] // 2, 3)
        k, kp = full.intrinsics, preview.intrinsics
        assert (kp.width, kp.height) == (k.width // 2, k.height // 2)
        assert kp.fx == pytest.approx(k.fx / 2, rel=1e-6) and kp.fy == pytest.approx(k.fy / 2, rel=1e-6)
        assert np.array_equal(preview.cam_to_world, full.cam_to_world)
        # The same picture: the full frame averaged down matches it (edges aside).
        down = full.rgb.reshape(k.height // 2, 2, k.width // 2, 2, 3).mean(axis=(1, 3))
        assert float(np.median(np.abs(down - preview.rgb.astype(np.float64)))) < 3.0
        assert preview.meta["depth_noise"] == "none"
        # A preview is not a capture: the next capture draws the noise it would have drawn anyway.
        without.capture()
        assert np.array_equal(with_previews.capture().depth, without.capture().depth, equal_nan=True)
        with pytest.raises(ValueError, match="scale"):
            with_previews.capture_preview(0.0)
    finally:
        with_previews.close()
        without.close()
