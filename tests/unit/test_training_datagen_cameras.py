"""Training views from random cameras (``DatagenConfig.random_views``): the last K views of a scene are the
training split's random cameras, never an evaluation or tuning camera, and the cache key changes with K
(and only with K > 0, so caches of default + jitter views stay valid)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera import CameraConfig
from sim.cameras import random_camera
from training.embedded.datagen import MAX_VIEWS, DatagenConfig, _camera_for_view


def test_the_last_views_are_training_cameras_and_the_first_is_the_default() -> None:
    cfg = DatagenConfig(num_scenes=1, seed=100000, views_per_scene=6, random_views=3)
    rng = np.random.default_rng(0)
    cams = [_camera_for_view(v, rng, cfg, 100123) for v in range(6)]
    assert cams[0] == CameraConfig()
    assert cams[3:] == [random_camera(100123 * MAX_VIEWS + v, "train") for v in (3, 4, 5)]
    jittered = cams[1:3]
    assert all(c.width == 640 and c != CameraConfig() for c in jittered)
    held_out = {random_camera(i, s).eye for s in ("eval", "tune") for i in range(64)}
    assert not {c.eye for c in cams[3:]} & held_out


def test_random_views_change_the_cache_key_only_when_used() -> None:
    plain = DatagenConfig(num_scenes=200, seed=100000, views_per_scene=8)
    assert plain.key() == "d07d61d98387"  # the shipped model's data: its key before random_views existed
    assert DatagenConfig(num_scenes=200, seed=100000, views_per_scene=8, random_views=4).key() != plain.key()
    with pytest.raises(ValueError):
        DatagenConfig(num_scenes=1, seed=0, views_per_scene=4, random_views=4)  # view 0 stays the default


def test_the_table_reference_changes_the_cache_key_only_when_given() -> None:
    plain = DatagenConfig(num_scenes=200, seed=100000, views_per_scene=8)
    balanced = DatagenConfig(num_scenes=200, seed=100000, views_per_scene=8, support_rgb=(143.0, 123.0, 95.0))
    assert balanced.key() != plain.key()
    assert plain.key() == "d07d61d98387"
