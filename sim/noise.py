"""Depth noise for the sim camera: the clutter protocol's ``dex`` model and a structured-light ``sensor`` model.

``dex`` (VGN / GIGA's ``apply_dex_noise``, from Dex-Net): the whole image is multiplied by one factor drawn
from Gamma(shape 1000, scale 0.001) (mean 1, std 1/sqrt(1000) = 0.0316), then with probability 0.5 a
Gaussian field is added: i.i.d. N(0, 5 mm) samples on a grid at a quarter of the resolution, upsampled
bilinearly. The one difference from their code: the coarse samples sit on every 4th pixel (``field[::4,
::4]`` is the coarse grid exactly; skimage's resize puts them half a cell off), so the 5 mm is measurable;
between samples bilinear interpolation lowers the per-pixel spread (to 2/3 of sigma on average, as in theirs).

``sensor`` = ``dex`` plus what a structured-light (or active stereo) depth camera does where depth jumps:

- **projector shadow**: surfaces the projector cannot see because a nearer object is in the way (it sits
  ``baseline_m`` to the camera's right, as on a RealSense or Kinect) return nothing. Exact for a rectified
  pair: pixel ``u`` with depth ``z`` meets the projector at column ``u - fx * b / z``; it is shadowed when a
  pixel to its right (nearer) maps to the same or a smaller projector column. The band is
  ``fx * b * (1/z_near - 1/z_far)`` pixels wide (about 2 px at 1 m for a 10 cm step);
- **edge dropout**: pixels next to a depth discontinuity are missing with probability ``edge_drop_prob``;
- **flying pixels**: other pixels next to a discontinuity, with probability ``flying_prob``, read a depth
  between the near and the far side (mixed returns);
- **random dropout**: a small fraction ``random_drop_fraction`` of all pixels is missing.

Missing pixels are NaN (the frame's "unknown", as the background already is). Everything is drawn from the
``numpy.random.Generator`` passed in, in a fixed order, so a seed gives the same noise every time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

DepthNoise = Literal["none", "dex", "sensor"]
DEPTH_NOISE_KINDS: tuple[str, ...] = get_args(DepthNoise)

FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class DexNoise:
    """The protocol's parameters (VGN / GIGA ``apply_dex_noise``)."""

    gamma_shape: float = 1000.0
    gamma_scale: float = 0.001
    field_sigma_m: float = 0.005
    field_downsample: int = 4
    field_rate: float = 0.5


@dataclass(frozen=True)
class SensorNoise:
    """Structured-light edge effects (added on top of :class:`DexNoise`)."""

    baseline_m: float = 0.05
    edge_jump_m: float = 0.01
    edge_drop_prob: float = 0.4
    flying_prob: float = 0.3
    random_drop_fraction: float = 0.002


@dataclass(frozen=True)
class NoiseDraw:
    """What one application drew (for tests, logs and the frame's meta)."""

    kind: str
    gamma: float = 1.0
    field_applied: bool = False
    shadow_pixels: int = 0
    dropped_pixels: int = 0
    flying_pixels: int = 0


def check_kind(kind: str) -> DepthNoise:
    if kind not in DEPTH_NOISE_KINDS:
        raise ValueError(f"unknown depth noise {kind!r}; expected one of {DEPTH_NOISE_KINDS}")
    return kind  # type: ignore[return-value]


def upsample_field(coarse: npt.ArrayLike, shape: tuple[int, int], step: int) -> FloatArray:
    """Bilinear upsampling of a coarse grid whose sample (i, j) sits at pixel (i*step, j*step); pixels past
    the last sample take the edge value."""
    c = np.asarray(coarse, dtype=np.float64)
    h, w = shape

    def weights(n: int, m: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp], npt.NDArray[np.float64]]:
        pos: npt.NDArray[np.float64] = np.minimum(np.arange(n, dtype=np.float64) / step, float(m - 1))
        i0 = np.floor(pos).astype(np.intp)
        i1 = np.minimum(i0 + 1, m - 1).astype(np.intp)
        return i0, i1, pos - i0.astype(np.float64)

    r0, r1, tr = weights(h, c.shape[0])
    c0, c1, tc = weights(w, c.shape[1])
    rows = c[r0] * (1.0 - tr)[:, None] + c[r1] * tr[:, None]
    out = rows[:, c0] * (1.0 - tc)[None, :] + rows[:, c1] * tc[None, :]
    return out.astype(np.float32)


def dex_field(rng: np.random.Generator, shape: tuple[int, int], params: DexNoise = DexNoise()) -> FloatArray:
    """The additive Gaussian field: N(0, sigma) on a grid at 1/downsample resolution, upsampled."""
    step = params.field_downsample
    coarse = rng.standard_normal((max(1, shape[0] // step), max(1, shape[1] // step))) * params.field_sigma_m
    return upsample_field(coarse, shape, step)


def apply_dex(
    depth: npt.ArrayLike, rng: np.random.Generator, params: DexNoise = DexNoise()
) -> tuple[FloatArray, float, FloatArray | None]:
    """(noisy depth, the gamma factor, the field added or None). NaN stays NaN."""
    d = np.asarray(depth, dtype=np.float32)
    gamma = float(rng.gamma(params.gamma_shape, params.gamma_scale))
    out = d * np.float32(gamma)
    field: FloatArray | None = None
    if rng.random() < params.field_rate:
        field = dex_field(rng, (d.shape[0], d.shape[1]), params)
        valid = np.isfinite(out) & (out > 0)
        out = np.where(valid, out + field, out).astype(np.float32)
    return out, gamma, field


def depth_edges(depth: npt.ArrayLike, jump_m: float = 0.01) -> BoolArray:
    """Valid pixels with a 4-neighbour more than ``jump_m`` nearer or farther (no return, NaN, counts as
    far): both sides of every depth discontinuity."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    z = np.where(valid, d, np.float32(1e6))  # no return: very far (two of them: no jump)
    edge = np.zeros(d.shape, dtype=bool)
    across = np.abs(z[:, 1:] - z[:, :-1]) > jump_m
    edge[:, 1:] |= across
    edge[:, :-1] |= across
    down = np.abs(z[1:] - z[:-1]) > jump_m
    edge[1:] |= down
    edge[:-1] |= down
    return edge & valid


def projector_shadow(depth: npt.ArrayLike, fx: float, baseline_m: float) -> BoolArray:
    """Pixels the projector (``baseline_m`` to the camera's +x, rectified) cannot light: a nearer surface to
    their right maps to the same or a smaller projector column."""
    d = np.asarray(depth, dtype=np.float64)
    valid = np.isfinite(d) & (d > 0)
    if baseline_m <= 0.0:
        return np.zeros(d.shape, dtype=bool)
    u = np.arange(d.shape[1], dtype=np.float64)[None, :]
    proj = np.full(d.shape, np.inf)
    np.subtract(u, fx * baseline_m / np.where(valid, d, 1.0), out=proj, where=valid)
    # smallest projector column among the pixels strictly to the right
    right_min = np.full(d.shape, np.inf)
    right_min[:, :-1] = np.minimum.accumulate(proj[:, :0:-1], axis=1)[:, ::-1]
    return valid & (right_min <= proj - 1e-6)


def _cross_min_max(a: npt.NDArray[np.float32]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Per pixel, the smallest and largest finite value over itself and its 4 neighbours (NaN: none)."""
    pad = np.pad(a, 1, constant_values=np.nan)
    h, w = a.shape
    views = (pad[1 : h + 1, 1 : w + 1], pad[:h, 1 : w + 1], pad[2:, 1 : w + 1], pad[1 : h + 1, :w], pad[1 : h + 1, 2:])
    lo, hi = views[0].copy(), views[0].copy()
    for v in views[1:]:
        np.fmin(lo, v, out=lo)
        np.fmax(hi, v, out=hi)
    return lo, hi


def apply_sensor(
    depth: npt.ArrayLike,
    rng: np.random.Generator,
    fx: float,
    dex: DexNoise = DexNoise(),
    params: SensorNoise = SensorNoise(),
) -> tuple[FloatArray, NoiseDraw]:
    """``dex`` noise plus projector shadows, edge dropout, flying pixels and random dropout."""
    clean = np.asarray(depth, dtype=np.float32)
    edges = depth_edges(clean, params.edge_jump_m)
    shadow = projector_shadow(clean, fx, params.baseline_m)
    noisy, gamma, field = apply_dex(clean, rng, dex)
    ys, xs = np.nonzero(edges)
    u_edge = rng.random(ys.size)
    u_mix = rng.random(ys.size).astype(np.float32)
    u_drop = rng.random(clean.shape, dtype=np.float32)
    drop_e = u_edge < params.edge_drop_prob
    fly_e = ~drop_e & ~shadow[ys, xs] & (u_edge < params.edge_drop_prob + params.flying_prob)
    flying = np.zeros(clean.shape, dtype=bool)
    if fly_e.any():
        lo, hi = _cross_min_max(noisy)
        fy, fx_ = ys[fly_e], xs[fly_e]
        lo_f, hi_f = lo[fy, fx_], hi[fy, fx_]
        # a neighbour with no return has no depth to mix with: only pixels between two surfaces fly
        ok = np.isfinite(lo_f) & np.isfinite(hi_f) & (hi_f - lo_f > params.edge_jump_m)
        noisy[fy[ok], fx_[ok]] = lo_f[ok] + u_mix[fly_e][ok] * (hi_f[ok] - lo_f[ok])
        flying[fy[ok], fx_[ok]] = True
    missing = shadow | (u_drop < params.random_drop_fraction)
    missing[ys[drop_e], xs[drop_e]] = True
    missing &= np.isfinite(clean)
    noisy[missing] = np.nan
    return noisy, NoiseDraw(
        kind="sensor",
        gamma=gamma,
        field_applied=field is not None,
        shadow_pixels=int(shadow.sum()),
        dropped_pixels=int(missing.sum()),
        flying_pixels=int(flying.sum()),
    )


def apply_depth_noise(
    depth: npt.ArrayLike,
    kind: str,
    rng: np.random.Generator,
    fx: float | None = None,
    dex: DexNoise = DexNoise(),
    sensor: SensorNoise = SensorNoise(),
) -> tuple[FloatArray, NoiseDraw]:
    """Apply ``kind`` ('none', 'dex', 'sensor') to a metric depth image (NaN = no return). ``fx`` (pixels)
    is needed for 'sensor' (the projector shadow's width). Returns a new float32 array."""
    kind = check_kind(kind)
    d = np.asarray(depth, dtype=np.float32)
    if kind == "none":
        return d.copy(), NoiseDraw(kind="none")
    if kind == "dex":
        out, gamma, field = apply_dex(d, rng, dex)
        return out, NoiseDraw(kind="dex", gamma=gamma, field_applied=field is not None)
    if fx is None:
        raise ValueError("sensor noise needs the camera's fx")
    return apply_sensor(d, rng, fx, dex, sensor)


def noise_rng(seed: int, capture_key: int) -> np.random.Generator:
    """The generator for one capture: a function of (seed, capture key) only."""
    if seed < 0 or capture_key < 0:
        raise ValueError("noise seed and capture key must be >= 0")
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(capture_key)]))
