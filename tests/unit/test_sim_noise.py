"""Depth noise (sim.noise): the dex model's statistics, determinism, and the sensor model's edge effects."""

from __future__ import annotations

import numpy as np
import pytest

from sim.camera import CameraConfig
from sim.noise import (
    DexNoise,
    SensorNoise,
    apply_depth_noise,
    depth_edges,
    noise_rng,
    projector_shadow,
    upsample_field,
)


def _dex_draws(n: int, shape: tuple[int, int] = (64, 64)) -> list[tuple[float, bool, np.ndarray]]:
    depth = np.full(shape, 1.0, dtype=np.float32)
    out = []
    for key in range(n):
        noisy, draw = apply_depth_noise(depth, "dex", noise_rng(7, key))
        out.append((draw.gamma, draw.field_applied, noisy.astype(np.float64) - draw.gamma * 1.0))
    return out


@pytest.fixture(scope="module")
def dex_draws() -> list[tuple[float, bool, np.ndarray]]:
    return _dex_draws(3000)


def test_dex_gamma_factor_mean_one_std_sqrt_k_theta(dex_draws: list[tuple[float, bool, np.ndarray]]) -> None:
    gammas = np.array([g for g, _, _ in dex_draws])
    assert abs(gammas.mean() - 1.0) < 0.002  # k * theta = 1
    assert abs(gammas.std() - np.sqrt(1000) * 0.001) < 0.0015  # sqrt(k) * theta = 0.0316
    # one factor for the whole image: without the field, noisy / depth is that factor at every pixel
    plain = [res for _, applied, res in dex_draws if not applied]
    assert plain and all(np.abs(r).max() < 1e-6 for r in plain)


def test_dex_field_on_half_the_draws_with_5mm_sigma(dex_draws: list[tuple[float, bool, np.ndarray]]) -> None:
    applied = [res for _, on, res in dex_draws if on]
    assert abs(len(applied) / len(dex_draws) - 0.5) < 0.035
    coarse = np.concatenate([r[::4, ::4].ravel() for r in applied])  # the quarter-resolution samples
    assert abs(coarse.std() - 0.005) < 0.0002
    assert abs(coarse.mean()) < 0.0002
    # in between, bilinear interpolation averages neighbours: per pixel about 0.69 sigma, correlated
    full = np.stack(applied)
    assert 0.0030 < full.std() < 0.0038
    near = np.corrcoef(full[:, 10, 10], full[:, 10, 11])[0, 1]
    far = np.corrcoef(full[:, 10, 10], full[:, 10, 30])[0, 1]
    assert near > 0.7 and abs(far) < 0.1


def test_upsample_field_keeps_samples_on_the_grid() -> None:
    coarse = np.arange(12, dtype=np.float64).reshape(3, 4)
    up = upsample_field(coarse, (12, 16), 4)
    assert up.shape == (12, 16)
    np.testing.assert_allclose(up[::4, ::4], coarse)
    np.testing.assert_allclose(up[0, 2], 0.5)  # halfway between samples 0 and 1
    np.testing.assert_allclose(up[-1, -1], coarse[-1, -1])  # past the last sample: the edge value


def test_noise_is_deterministic_per_seed_and_capture_and_keeps_nan() -> None:
    depth = np.full((48, 64), 0.9, dtype=np.float32)
    depth[:5] = np.nan
    for kind in ("dex", "sensor"):
        a, _ = apply_depth_noise(depth, kind, noise_rng(3, 5), fx=300.0)
        b, _ = apply_depth_noise(depth, kind, noise_rng(3, 5), fx=300.0)
        c, _ = apply_depth_noise(depth, kind, noise_rng(3, 6), fx=300.0)
        d, _ = apply_depth_noise(depth, kind, noise_rng(4, 5), fx=300.0)
        assert a.tobytes() == b.tobytes()
        assert a.tobytes() != c.tobytes() and a.tobytes() != d.tobytes()
        assert np.isnan(a[:5]).all()
        assert a.dtype == np.float32
    none, draw = apply_depth_noise(depth, "none", noise_rng(3, 5))
    assert draw.kind == "none" and np.array_equal(none, depth, equal_nan=True)
    with pytest.raises(ValueError):
        apply_depth_noise(depth, "gaussian", noise_rng(0, 0))
    with pytest.raises(ValueError):
        apply_depth_noise(depth, "sensor", noise_rng(0, 0))  # no fx


def _step_scene() -> tuple[np.ndarray, slice, slice]:
    """A table at 1.0 m with a 40 x 40 px box top at 0.9 m in the middle; background (NaN) along the top."""
    depth = np.full((120, 160), 1.0, dtype=np.float32)
    depth[:10] = np.nan
    rows, cols = slice(40, 80), slice(60, 100)
    depth[rows, cols] = 0.9
    return depth, rows, cols


def test_projector_shadow_falls_left_of_near_objects_with_the_stereo_width() -> None:
    depth, rows, cols = _step_scene()
    fx, b = 500.0, 0.05
    shadow = projector_shadow(depth, fx, b)
    width = fx * b * (1 / 0.9 - 1 / 1.0)  # 2.8 px
    band = shadow[rows, : cols.start]
    assert band[:, cols.start - 2 :].all()  # the two columns next to the box's left side
    assert not band[:, : cols.start - int(np.ceil(width))].any()
    assert not shadow[rows, cols].any() and not shadow[rows, cols.stop :].any()  # box top and its right side lit
    assert shadow.sum() == pytest.approx(40 * width, abs=40)


def test_sensor_noise_drops_and_mixes_pixels_at_depth_edges() -> None:
    depth, rows, cols = _step_scene()
    edges = depth_edges(depth, 0.01)
    assert edges[rows.start, cols.start + 5] and edges[rows.start - 1, cols.start + 5]  # both sides of the step
    assert not edges[100, 20]
    near_edge = np.zeros_like(edges)
    ys, xs = np.nonzero(edges | projector_shadow(depth, 500.0, 0.05))
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            near_edge[np.clip(ys + dy, 0, 119), np.clip(xs + dx, 0, 159)] = True
    valid = np.isfinite(depth)
    missing_near, missing_far, flying_far, flying_near = [], [], 0, 0
    for key in range(40):
        noisy, draw = apply_depth_noise(depth, "sensor", noise_rng(11, key), fx=500.0)
        missing = np.isnan(noisy) & valid
        assert draw.dropped_pixels == missing.sum() and draw.shadow_pixels > 0
        missing_near.append(missing[near_edge & valid].mean())
        missing_far.append(missing[~near_edge & valid].mean())
        # flying pixels: a depth well between the box top (0.9) and the table (1.0), after the gamma factor
        mid = valid & ~missing & (np.abs(noisy / draw.gamma - 0.95) < 0.035)
        flying_near += int(mid[near_edge].sum())
        flying_far += int(mid[~near_edge].sum())
    assert np.mean(missing_near) > 0.15  # shadow + edge dropout (the band is 3 px wide; edges are 1-2 of them)
    assert np.mean(missing_near) > 30 * np.mean(missing_far)
    assert np.mean(missing_far) < 0.005  # only the 0.2 % random dropout away from edges
    assert np.mean(missing_far) > 0.0005
    assert flying_near > 40 * 20 and flying_far < 40 * 2  # mixed depths at the edges only (the field shifts a few)


def test_sensor_parameters_switch_effects_off() -> None:
    depth, _, _ = _step_scene()
    quiet = SensorNoise(baseline_m=0.0, edge_drop_prob=0.0, flying_prob=0.0, random_drop_fraction=0.0)
    noisy, draw = apply_depth_noise(depth, "sensor", noise_rng(0, 0), fx=500.0, sensor=quiet, dex=DexNoise(field_rate=0.0))
    assert draw.dropped_pixels == 0 and draw.flying_pixels == 0
    np.testing.assert_allclose(noisy, depth * np.float32(draw.gamma), rtol=1e-6)


def test_camera_config_validates_noise() -> None:
    assert CameraConfig().depth_noise == "none"
    assert CameraConfig(depth_noise="dex", noise_seed=3).noise_seed == 3
    with pytest.raises(ValueError):
        CameraConfig(depth_noise="kinect")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        CameraConfig(noise_seed=-1)
