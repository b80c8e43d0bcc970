"""Camera variants the benchmarks and the training share: named ones and seeded random poses.

Named variants (:data:`NAMED_CAMERAS`):

- ``default``: :class:`~sim.camera.CameraConfig` as it is (in front of the table, looking down at ~60 deg);
- ``top-down``: straight down from 1.3 m over the table's middle, the robot at the image's top edge as in the
  default view (image right is world +y, as there);
- ``low-res``: the default pose at 424x240;
- ``side``: from the table's -y side, 0.95 m out and 0.8 m up, looking at the placing region;
- ``low-angle``: from in front of the table, 0.35 m up (about 25 deg above the table);
- ``narrow`` / ``wide``: the default pose with a 40 / 75 deg vertical field of view;
- ``dim``: the default pose at 0.5x exposure; ``warm``: a warm white balance (r, g, b) = (1.1, 0.95, 0.75).

Random variants: :func:`random_camera` (index, split) looks at a point of the placing region from 0.5-1.5 m,
from 20 deg above the table to straight down, from any azimuth on the table's open sides (the robot's side
excluded), rolled up to +-15 deg, with a 40-75 deg vertical field of view, 320-1280 px wide at 4:3 or 16:9,
0.6-1.3x exposure and a mild tint. Each split draws from its own seed stream (``CAMERA_SEED_STREAMS``), so
the cameras a training run renders (``train``), those used to choose anything (``tune``) and those that
report results (``eval``, what ``random:N`` means) are disjoint by construction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from sim.camera import CameraConfig, camera_at

CameraSplit = Literal["train", "tune", "eval"]
CAMERA_SPLITS: tuple[CameraSplit, ...] = get_args(CameraSplit)
CAMERA_SEED_STREAMS: dict[CameraSplit, int] = {"train": 24_101, "tune": 24_202, "eval": 24_303}
"""The first word of each split's seed sequence: ``default_rng([stream, index])``."""
RANDOM_PREFIX: dict[CameraSplit, str] = {"eval": "random", "tune": "random-tune", "train": "random-train"}
"""``random:N`` names N evaluation cameras, ``random-tune:N`` tuning ones, ``random-train:N`` training ones."""

PLACE_CENTER_XY = (0.50, -0.03)
"""The middle of the sim's placing region (``sim.scene.PLACE_X`` / ``PLACE_Y``)."""
TABLE_MIDDLE_XY = (0.45, 0.0)
"""``sim.scene.TABLE_CENTER_XY``."""
ROBOT_SIDE = (-1.0, 0.0)
"""Horizontal direction from the table to the robot: the top of the operator's usual image."""

RANDOM_TARGET_X = (0.38, 0.62)
RANDOM_TARGET_Y = (-0.22, 0.16)
RANDOM_DISTANCE_M = (0.5, 1.5)
RANDOM_ELEVATION_DEG = (20.0, 90.0)
RANDOM_AZIMUTH_DEG = (-110.0, 110.0)
"""Azimuth of the eye around the target, 0 = in front of the table (+x, the default camera's side)."""
RANDOM_ROLL_DEG = 15.0
RANDOM_FOV_DEG = (40.0, 75.0)
RANDOM_WIDTH_PX = (320, 1280)
RANDOM_EXPOSURE = (0.6, 1.3)
RANDOM_TINT = 0.1


@dataclass(frozen=True)
class CameraVariant:
    """A named camera: what a benchmark result reports as ``"camera"`` and the config that renders it."""

    name: str
    config: CameraConfig


def looking_at(
    target: tuple[float, float, float], distance_m: float, elevation_deg: float, azimuth_deg: float,
    roll_deg: float = 0.0,
) -> npt.NDArray[np.float64]:
    """The cam_to_world (OpenCV frame) of a camera ``distance_m`` from ``target``, ``elevation_deg`` above the
    table (90: straight down) at ``azimuth_deg`` around it (0: on the +x side, looking towards the robot),
    rolled by ``roll_deg`` about its optical axis. Unrolled, the image's up is the vertical plane's upward
    direction, which straight down is the direction away from the camera's azimuth (towards the robot for
    azimuth 0), so the image keeps the operator's orientation at every elevation."""
    el, az, roll = np.deg2rad([elevation_deg, azimuth_deg, roll_deg])
    away = -np.array([np.cos(az), np.sin(az), 0.0])  # horizontal, from the eye's side towards the target
    z_world = np.array([0.0, 0.0, 1.0])
    forward = np.cos(el) * away - np.sin(el) * z_world
    up = np.sin(el) * away + np.cos(el) * z_world
    side = np.cross(forward, up)
    up = np.cos(roll) * up + np.sin(roll) * side
    y_cam = -up
    x_cam = np.cross(y_cam, forward)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2] = x_cam, y_cam, forward
    pose[:3, 3] = np.asarray(target, dtype=np.float64) - distance_m * forward
    return pose


def _named(name: str) -> CameraConfig:
    base = CameraConfig()
    if name == "default":
        return base
    if name == "top-down":
        return camera_at(base, looking_at((*TABLE_MIDDLE_XY, 0.0), 1.3, 90.0, 0.0))
    if name == "low-res":
        return replace(base, width=424, height=240)
    if name == "side":
        return replace(base, eye=(0.45, -0.95, 0.8), target=(*PLACE_CENTER_XY, 0.0))
    if name == "low-angle":
        return replace(base, eye=(1.30, -0.03, 0.35), target=(*PLACE_CENTER_XY, 0.0))
    if name == "narrow":
        return replace(base, fov_deg=40.0)
    if name == "wide":
        return replace(base, fov_deg=75.0)
    if name == "dim":
        return replace(base, exposure=0.5)
    if name == "warm":
        return replace(base, tint=(1.1, 0.95, 0.75))
    raise ValueError(f"unknown camera {name!r} (named: {', '.join(NAMED_CAMERAS)}; or random:N, random-tune:N)")


NAMED_CAMERAS: tuple[str, ...] = ("default", "top-down", "low-res", "side", "low-angle", "narrow", "wide", "dim", "warm")


def named_camera(name: str) -> CameraConfig:
    """The config of a named variant (see the module); ValueError naming the known ones otherwise."""
    if name not in NAMED_CAMERAS:
        raise ValueError(f"unknown camera {name!r} (named: {', '.join(NAMED_CAMERAS)}; or random:N, random-tune:N)")
    return _named(name)


def random_camera(index: int, split: CameraSplit) -> CameraConfig:
    """Random camera ``index`` of ``split`` (see the module for the distribution); the same arguments always
    give the same camera, and different splits never share a seed."""
    if index < 0:
        raise ValueError("a random camera's index must be >= 0")
    rng = np.random.default_rng([CAMERA_SEED_STREAMS[split], index])
    target = (float(rng.uniform(*RANDOM_TARGET_X)), float(rng.uniform(*RANDOM_TARGET_Y)), 0.0)
    distance = float(rng.uniform(*RANDOM_DISTANCE_M))
    # uniform in sin(elevation) would favour high views; uniform in the angle covers low ones as often
    elevation = float(rng.uniform(*RANDOM_ELEVATION_DEG))
    azimuth = float(rng.uniform(*RANDOM_AZIMUTH_DEG))
    roll = float(rng.uniform(-RANDOM_ROLL_DEG, RANDOM_ROLL_DEG))
    fov = float(rng.uniform(*RANDOM_FOV_DEG))
    width = int(rng.integers(RANDOM_WIDTH_PX[0] // 8, RANDOM_WIDTH_PX[1] // 8 + 1)) * 8
    height = round(width * (3 / 4 if rng.random() < 0.5 else 9 / 16))
    exposure = float(rng.uniform(*RANDOM_EXPOSURE))
    t = rng.uniform(-RANDOM_TINT, RANDOM_TINT, 3)
    light = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(0.4, 1.5)))
    base = CameraConfig(width=width, height=height, fov_deg=fov, exposure=exposure,
                        tint=(1.0 + float(t[0]), 1.0 + float(t[1]), 1.0 + float(t[2])), light_direction=light)
    return camera_at(base, looking_at(target, distance, elevation, azimuth, roll))


def _split_named(prefix: str) -> CameraSplit | None:
    """The split whose ``random...:N`` prefix is ``prefix`` (see :data:`RANDOM_PREFIX`)."""
    for split in CAMERA_SPLITS:
        if RANDOM_PREFIX[split] == prefix:
            return split
    return None


def _single_random(word: str) -> CameraVariant | None:
    """``random-4`` / ``random-tune-13``: the one random camera a result reported under that name."""
    head, _, index = word.rpartition("-")
    split = _split_named(head)
    if split is None or not index.isdigit():
        return None
    return CameraVariant(word, random_camera(int(index), split))


def parse_cameras(text: str) -> list[CameraVariant]:
    """'default,top-down,random:3' -> the variants in order (``random:3`` expands to ``random-0`` ..
    ``random-2`` of the eval split, ``random-tune:3`` to the tune split's; ``random-4`` or ``random-tune-13``
    name one camera as results report it); ValueError on an unknown or repeated name."""
    out: list[CameraVariant] = []
    for word in (w.strip() for w in text.split(",")):
        if not word:
            continue
        head, _, count = word.partition(":")
        split = _split_named(head)
        single = None if count else _single_random(word)
        if split is not None and count.isdigit() and int(count) > 0:
            for i in range(int(count)):
                out.append(CameraVariant(f"{head}-{i}", random_camera(i, split)))
        elif count:
            raise ValueError(f"bad camera {word!r}: random:N, random-tune:N or random-train:N with N >= 1")
        elif single is not None:
            out.append(single)
        else:
            out.append(CameraVariant(word, named_camera(word)))
    names = [v.name for v in out]
    if not out or len(set(names)) != len(names):
        raise ValueError(f"--camera needs distinct cameras, got {text!r}")
    return out
