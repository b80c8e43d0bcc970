"""core.geometry's scalar helpers give numpy's answers bit for bit (the planner's results must not
move when its hot path drops np.cross / np.clip for them)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from core.geometry import clamp, cross3


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_cross3_is_np_cross_bit_for_bit_in_its_dtype(dtype: type[np.floating]) -> None:
    rng = np.random.default_rng(7)
    for _ in range(2000):
        a, b = rng.normal(size=3).astype(dtype), rng.normal(size=3).astype(dtype)
        for x, y in ((a, b), (a, b.astype(np.float64)), ([0.0, 0.0, 1.0], a)):
            expected, got = np.cross(x, y), cross3(x, y)
            assert got.dtype == expected.dtype
            assert np.array_equal(got, expected)
    assert np.array_equal(cross3([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])
    with pytest.raises(ValueError):
        cross3([1.0, 2.0], [3.0, 4.0, 5.0])


def test_clamp_is_np_clip_for_scalars() -> None:
    values = (-2.5, -0.0, 0.0, 0.3, 1.0, 7.0, math.inf, -math.inf, np.float64(0.42), np.float32(1.5),
              np.float32(0.09), np.float32(-0.01), np.float64(0.09), np.array(0.09, np.float32))
    for value in values:
        for lo, hi in ((0.0, 1.0), (0.0, 0.08)):  # 0.08 is not a float32: np.clip rounds it for a float32
            assert clamp(value, lo, hi) == float(np.clip(value, lo, hi)), (value, lo, hi)
            assert isinstance(clamp(value, lo, hi), float)
    assert math.isnan(clamp(math.nan, 0.0, 1.0))
