"""Spatial words mean the camera image's directions for any camera pose: objects are placed where chosen
pixels' rays meet the table, and left / right / nearest / farthest / in front of / behind must follow those
pixels' columns and rows (bottom = near), for the default camera, straight down (plain and rolled), from
the side, from low, and rolled while looking obliquely."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pytest

from core.detection import ObjectProposal, Relation
from perception.spatial import depth_at, far_direction, lateral_at, resolve
from sim.camera import camera_pose
from sim.cameras import looking_at, named_camera

FX = FY = 460.0
CX, CY = 319.5, 239.5
# (u, v) of each object's footprint centre: columns and rows far enough apart to order unambiguously
PIXELS = [(90, 400), (320, 250), (560, 90), (200, 140), (450, 360)]
HEIGHTS = [0.03, 0.12, 0.05, 0.09, 0.04]


def _pose(name: str) -> npt.NDArray[np.float64]:
    if name in ("default", "top-down", "side", "low-angle"):
        return camera_pose(named_camera(name))
    if name == "top-down-rolled":
        return looking_at((0.45, 0.0, 0.0), 1.3, 90.0, 0.0, 30.0)
    if name == "oblique-rolled":
        return looking_at((0.5, -0.05, 0.0), 0.9, 50.0, 35.0, -15.0)
    raise ValueError(name)


CAMERAS = ("default", "top-down", "top-down-rolled", "side", "low-angle", "oblique-rolled")


def _on_table(pose: npt.NDArray[np.float64], u: float, v: float) -> npt.NDArray[np.float64]:
    ray = pose[:3, :3] @ np.array([(u - CX) / FX, (v - CY) / FY, 1.0])
    t = -pose[2, 3] / ray[2]
    assert t > 0, "the pixel's ray must meet the table in front of the camera"
    return pose[:3, 3] + t * ray


def _proposal(i: int, footprint: npt.NDArray[np.float64], height: float) -> ObjectProposal:
    return ObjectProposal(
        proposal_id=i,
        mask=np.zeros((0, 0), dtype=bool),
        box_xyxy=(0, 0, 0, 0),
        points=np.zeros((0, 3)),
        colors=np.zeros((0, 3), dtype=np.uint8),
        center=footprint + np.array([0.0, 0.0, height / 2.0]),
        extents=np.array([0.05, 0.05, height]),
        rotation=np.eye(3),
    )


def _scene(name: str) -> tuple[npt.NDArray[np.float64], list[ObjectProposal]]:
    pose = _pose(name)
    return pose, [_proposal(i, _on_table(pose, u, v), h) for i, ((u, v), h) in enumerate(zip(PIXELS, HEIGHTS, strict=True))]


def _pick(cands: list[ObjectProposal], pose: npt.NDArray[np.float64], rel: Relation,
          ref: ObjectProposal | None = None) -> int:
    res = resolve(cands, [rel], pose, (lambda _name: ref) if ref is not None else None)
    assert not res.failed
    return res.order[0]


@pytest.mark.parametrize("camera", CAMERAS)
def test_superlatives_follow_the_image_columns_and_rows(camera: str) -> None:
    pose, cands = _scene(camera)
    us, vs = [u for u, _ in PIXELS], [v for _, v in PIXELS]
    assert _pick(cands, pose, Relation("leftmost")) == int(np.argmin(us))
    assert _pick(cands, pose, Relation("rightmost")) == int(np.argmax(us))
    assert _pick(cands, pose, Relation("nearest")) == int(np.argmax(vs))  # bottom edge: the near side
    assert _pick(cands, pose, Relation("farthest")) == int(np.argmin(vs))
    second_left = int(np.argsort(us)[1])
    assert _pick(cands, pose, Relation("leftmost", rank=2)) == second_left


@pytest.mark.parametrize("camera", CAMERAS)
def test_in_front_of_and_behind_compare_rows(camera: str) -> None:
    pose, cands = _scene(camera)
    ref = cands[1]  # the middle of the image
    v_ref = PIXELS[1][1]
    front = resolve(cands, [Relation("in_front_of", reference="x")], pose, lambda _n: ref)
    behind = resolve(cands, [Relation("behind", reference="x")], pose, lambda _n: ref)
    assert {cands[i].proposal_id for i in front.order} == {i for i, (_, v) in enumerate(PIXELS) if v > v_ref}
    assert {cands[i].proposal_id for i in behind.order} == {i for i, (_, v) in enumerate(PIXELS) if v < v_ref}


def test_straight_down_the_far_direction_is_the_image_up_and_height_does_not_count() -> None:
    pose = _pose("top-down")
    assert far_direction(pose) == pytest.approx(np.append((-pose[:3, 1])[:2], 0.0))
    # a tall object and a flat one on the same table spot: same depth, so neither is nearer
    spot = _on_table(pose, 300, 300)
    assert depth_at(spot + np.array([0.0, 0.0, 0.15]), pose) == pytest.approx(depth_at(spot, pose))


@pytest.mark.parametrize("camera", CAMERAS)
def test_lateral_is_the_image_column(camera: str) -> None:
    pose = _pose(camera)
    for u, v in PIXELS:
        assert lateral_at(_on_table(pose, u, v), pose) == pytest.approx((u - CX) / FX)


def test_the_default_camera_ranks_depth_where_it_looks() -> None:
    pose = _pose("default")
    forward = pose[:3, 2].copy()
    forward[2] = 0.0
    assert far_direction(pose) == pytest.approx(forward / np.linalg.norm(forward))


def test_a_camera_without_a_far_direction_falls_back_to_distance() -> None:
    # looking up at 45 deg towards +x with its image's down pointing forward and down: the horizontal parts
    # of forward and image-up cancel, so no table direction runs up this image
    pose = np.eye(4)
    pose[:3, 2] = np.array([1.0, 0.0, 1.0]) / np.sqrt(2)
    pose[:3, 1] = np.array([1.0, 0.0, -1.0]) / np.sqrt(2)
    pose[:3, 0] = np.cross(pose[:3, 1], pose[:3, 2])
    assert far_direction(pose) is None
    assert depth_at(np.array([0.3, 0.4, 0.0]), pose) == pytest.approx(0.5)
