"""Camera variants (``sim.cameras``): the named ones are where the module says, random ones are seeded,
in range and split-disjoint, and ``--camera`` text parses or is refused with the known names."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera import CameraConfig, camera_pose
from sim.cameras import (
    CAMERA_SPLITS,
    NAMED_CAMERAS,
    RANDOM_DISTANCE_M,
    RANDOM_FOV_DEG,
    RANDOM_WIDTH_PX,
    looking_at,
    named_camera,
    parse_cameras,
    random_camera,
)


def test_top_down_looks_straight_down_from_1_3_m_with_the_default_image_orientation() -> None:
    pose = camera_pose(named_camera("top-down"))
    default = camera_pose(CameraConfig())
    assert pose[:3, 2] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)
    assert pose[2, 3] == pytest.approx(1.3, abs=1e-6)
    # image right and image up point the same way on the table as in the default view
    assert pose[:3, 0] @ default[:3, 0] > 0.99
    assert (-pose[:3, 1])[:2] @ (-default[:3, 1])[:2] > 0


def test_named_variants_change_what_their_name_says() -> None:
    base = CameraConfig()
    assert (named_camera("low-res").width, named_camera("low-res").height) == (424, 240)
    assert named_camera("narrow").fov_deg == 40.0 and named_camera("wide").fov_deg == 75.0
    assert named_camera("narrow").eye == base.eye
    assert named_camera("dim").exposure < 1.0 and named_camera("dim").eye == base.eye
    elevation = np.degrees(np.arcsin(-camera_pose(named_camera("low-angle"))[2, 2]))
    assert 15.0 < elevation < 35.0
    assert named_camera("default") == base
    assert len(set(NAMED_CAMERAS)) == len(NAMED_CAMERAS)


@pytest.mark.parametrize("elevation, roll", [(20.0, 0.0), (55.0, 10.0), (90.0, 0.0), (90.0, -15.0)])
def test_looking_at_puts_the_target_on_the_optical_axis(elevation: float, roll: float) -> None:
    target = (0.5, -0.1, 0.0)
    pose = looking_at(target, 0.9, elevation, 30.0, roll)
    r = pose[:3, :3]
    assert r.T @ r == pytest.approx(np.eye(3), abs=1e-9) and np.linalg.det(r) == pytest.approx(1.0)
    in_cam = r.T @ (np.asarray(target) - pose[:3, 3])
    assert in_cam == pytest.approx([0.0, 0.0, 0.9], abs=1e-9)
    assert np.degrees(np.arcsin(-pose[2, 2])) == pytest.approx(elevation, abs=1e-6)
    # unrolled, the image's x axis is horizontal; roll turns it about the optical axis by the roll angle
    level = looking_at(target, 0.9, elevation, 30.0)
    assert level[2, 0] == pytest.approx(0.0, abs=1e-9)
    assert np.degrees(np.arccos(np.clip(level[:3, 0] @ pose[:3, 0], -1, 1))) == pytest.approx(abs(roll), abs=1e-6)
    assert level[:3, 2] == pytest.approx(pose[:3, 2])


def test_random_cameras_are_seeded_in_range_and_disjoint_across_splits() -> None:
    cams = {s: [random_camera(i, s) for i in range(12)] for s in CAMERA_SPLITS}
    assert random_camera(3, "eval") == cams["eval"][3]
    for split, group in cams.items():
        for c in group:
            assert RANDOM_WIDTH_PX[0] <= c.width <= RANDOM_WIDTH_PX[1], split
            assert RANDOM_FOV_DEG[0] <= c.fov_deg <= RANDOM_FOV_DEG[1]
            pose = camera_pose(c)
            dist = np.linalg.norm(np.asarray(c.target) - np.asarray(c.eye))
            assert dist == pytest.approx(1.0)  # camera_at: target one metre along the optical axis
            assert pose[2, 3] > 0.1  # above the table
            assert pose[2, 2] < 0  # looking down
    eyes = {s: {tuple(np.round(c.eye, 6)) for c in group} for s, group in cams.items()}
    assert not (eyes["train"] & eyes["eval"]) and not (eyes["tune"] & eyes["eval"]) and not (eyes["train"] & eyes["tune"])
    # the distance to the looked-at point on the table is in range: the eye's height over the ray's drop
    for c in cams["eval"]:
        pose = camera_pose(c)
        along = pose[2, 3] / -pose[2, 2]
        assert RANDOM_DISTANCE_M[0] - 1e-6 <= along <= RANDOM_DISTANCE_M[1] + 1e-6


def test_camera_text_parses_in_order_and_refuses_unknown_or_repeated_names() -> None:
    variants = parse_cameras("default,top-down,random:2,random-tune:1")
    assert [v.name for v in variants] == ["default", "top-down", "random-0", "random-1", "random-tune-0"]
    assert variants[2].config == random_camera(0, "eval") and variants[4].config == random_camera(0, "tune")
    one = parse_cameras("random-tune-13,random-4")
    assert [v.name for v in one] == ["random-tune-13", "random-4"]
    assert one[0].config == random_camera(13, "tune") and one[1].config == random_camera(4, "eval")
    for bad in ("sideways", "default,default", "random:0", "random:x", "", "random:2,random-1", "random-x"):
        with pytest.raises(ValueError):
            parse_cameras(bad)
