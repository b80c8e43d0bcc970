"""The embedded model's training-data rendering runs on the benchmarks' runner: the same crops with
one worker (in this process) and with two (a local Ray cluster)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from benchmarks.runner import RAY_PIN, ray_available
from training.embedded.datagen import ARRAY_KEYS, generate_crops

pytestmark = pytest.mark.slow


def test_one_and_two_ray_workers_render_the_same_crops() -> None:
    if not ray_available():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"ray is not installed; CI must install it ({RAY_PIN})")
        pytest.skip(f"ray is not installed here ({RAY_PIN})")
    kwargs = {"views_per_scene": 1, "cache_dir": None, "progress": False, "min_objects": 3, "max_objects": 3}
    one = generate_crops(3, 4242, workers=1, **kwargs)
    two = generate_crops(3, 4242, workers=2, **kwargs)
    assert len(one["rgb"]) > 0 and set(np.unique(one["scene"])) == {4242, 4243, 4244}
    for key in ARRAY_KEYS:
        assert one[key].shape == two[key].shape, key
        assert np.array_equal(one[key], two[key]), f"{key} differs between 1 and 2 workers"
