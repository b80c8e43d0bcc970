"""Depth noise: measuring it on the table, the per-pixel evidence noisy frames are judged by, flying
pixels and dropouts, and smoothing an object's depth before its cloud and box are made.

Depth noise moves a point along its pixel's ray, so its height above the table changes by the ray's
vertical component (the *gain*, 1 for a ray straight down, less for slanted ones) times the depth error.
Heights are therefore divided by the gain ("depth units") before the noise is measured or thresholded,
so one sigma holds over the whole table.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from perception.proposals.arrays import present_labels
from perception.proposals.config import ProposalConfig
from perception.proposals.plane import plane_height

MIN_GAIN = 0.05
"""Gains are clipped to at least this before dividing by them (rays nearly parallel to the table)."""

NOISE_SAMPLE_POINTS = 40_000
"""The table's spread is measured on a strided sample of about this many points: enough for a
robust spread, and cheaper than all of them."""

SMOOTHING_MAX_STEP = 0.015
"""A pixel whose depth differs from its object's window mean by more than this is a real edge inside
the object (a mug's rim over its inside) and keeps its depth."""


@dataclass(frozen=True)
class TableNoise:
    """The depth noise as the table shows it.

    sigma: the robust spread of the table's heights in depth units (m). gain: per point, the height
    change per unit depth change (see the module). stride: the step of the strided sample the spread
    is measured on.
    """

    sigma: float
    gain: npt.NDArray[np.float64]
    stride: int


@dataclass(frozen=True)
class NoiseEvidence:
    """What a noisy frame's points are judged by (per point, in the order of the frame's valid points).

    height: height above the table in depth units (NaN for flying pixels). window_mean: its mean over
    the ``core_window`` window (:func:`window_mean`). near_table: within 3 sigmas of the table.
    core_strict / core_lenient: the thresholds on ``window_mean`` for a core pixel, ``core_sigmas`` and
    half that many sigmas of the window-averaged table noise (at least ``above_plane_margin``). margin:
    the height (m) a point must clear to be above the table, ``noise_margin_sigmas`` sigmas.
    """

    sigma: float
    height: npt.NDArray[np.float64]
    window_mean: npt.NDArray[np.float64]
    near_table: npt.NDArray[np.bool_]
    core_strict: float
    core_lenient: float
    margin: npt.NDArray[np.float64]


def table_noise_sigma(height: npt.NDArray[np.float64], band: float = 0.02, max_points: int = 20_000) -> float:
    """Robust spread (1.4826 x MAD) of the heights of the table points (those within ``band`` of the
    fitted plane): the depth noise as the table shows it (0 for a noise-free render)."""
    near = height[np.abs(height) < band]
    if len(near) < 50:
        return 0.0
    if len(near) > max_points:
        near = near[:: len(near) // max_points + 1]
    med = float(np.median(near))
    return float(1.4826 * np.median(np.abs(near - med)))


def measure_table_noise(
    depth: npt.NDArray[np.floating],
    flat_idx: npt.NDArray[np.int64],
    height: npt.NDArray[np.float64],
    plane: npt.NDArray[np.float64],
    camera: npt.NDArray[np.float64],
    config: ProposalConfig,
) -> TableNoise:
    """The table's depth noise (:class:`TableNoise`) from the points' heights above ``plane`` and
    their depths; ``camera`` is the camera centre in the world."""
    z = depth.ravel()[flat_idx].astype(np.float64)
    gain = np.abs(height - float(plane_height(camera[None, :], plane)[0])) / np.maximum(z, 1e-6)
    stride = max(1, len(height) // NOISE_SAMPLE_POINTS)
    sigma = table_noise_sigma(height[::stride] / np.maximum(gain[::stride], MIN_GAIN))
    return TableNoise(sigma=sigma, gain=gain, stride=stride)


def flying_pixels(depth: npt.NDArray[np.floating], jump: float) -> npt.NDArray[np.bool_]:
    """Valid pixels whose depth differs from the median of their 3x3 neighbourhood by more than
    ``jump``: mixed returns at depth edges (they float between the near and the far surface) and
    lone pixels among holes. Pixels with no depth count as far (+inf) in the median."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    filled = np.where(valid, d, np.float32(np.inf)).astype(np.float32)
    # OpenCV's float median is defined for 3x3 and 5x5; +inf sorts last, so holes pull the median up.
    med = cv2.medianBlur(np.ascontiguousarray(np.minimum(filled, np.float32(1e4))), 3)
    return valid & (np.abs(d - med) > jump)


def has_dropouts(depth: npt.NDArray[np.floating], min_pixels: int = 20) -> bool:
    """Whether the depth image has missing pixels among valid ones (at least ``min_pixels`` pixels
    with no depth whose four neighbours all have one): a structured-light sensor's dropouts, not the
    background beyond the table. Such a sensor also mixes returns at depth edges (flying pixels)."""
    d = np.asarray(depth)
    valid = np.isfinite(d) & (d > 0)
    inner = ~valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1] & valid[1:-1, :-2] & valid[1:-1, 2:]
    return int(inner.sum()) >= min_pixels


def without_flying_pixels(
    height: npt.NDArray[np.float64],
    depth: npt.NDArray[np.floating],
    flat_idx: npt.NDArray[np.int64],
    sigma: float,
    config: ProposalConfig,
) -> npt.NDArray[np.float64]:
    """``height`` with NaN at the flying pixels (:func:`flying_pixels`, jump ``flying_jump`` or 4
    sigmas): neither object nor table, which is cheaper than dropping their points. The input itself is
    returned when there are none."""
    fly = flying_pixels(depth, max(config.flying_jump, 4.0 * sigma)).ravel()[flat_idx]
    if fly.any():
        height = height.copy()
        height[fly] = np.nan
    return height


def window_mean(
    values: npt.NDArray[np.float64], flat_idx: npt.NDArray[np.int64], shape: tuple[int, int], window: int
) -> npt.NDArray[np.float64]:
    """Per point, the mean of ``values`` (one per point, at pixel ``flat_idx``) over the valid pixels of
    the ``window`` x ``window`` window around it (values clipped to [-5 cm, 10 cm])."""
    h, w = shape
    k = max(3, int(window) | 1)
    hmap = np.zeros(h * w, np.float32)
    wmap = np.zeros(h * w, np.float32)
    ok = np.isfinite(values)  # flying pixels carry no height
    if ok.all():
        hmap[flat_idx] = np.clip(values, -0.05, 0.1)
        wmap[flat_idx] = 1.0
    else:
        hmap[flat_idx[ok]] = np.clip(values[ok], -0.05, 0.1)
        wmap[flat_idx[ok]] = 1.0
    num = cv2.blur(hmap.reshape(h, w), (k, k), borderType=cv2.BORDER_REFLECT_101)
    den = cv2.blur(wmap.reshape(h, w), (k, k), borderType=cv2.BORDER_REFLECT_101)
    return (num / np.maximum(den, 1e-6)).ravel()[flat_idx].astype(np.float64)


def noise_evidence(
    height: npt.NDArray[np.float64],
    flat_idx: npt.NDArray[np.int64],
    shape: tuple[int, int],
    noise: TableNoise,
    config: ProposalConfig,
) -> NoiseEvidence:
    """The per-point evidence (:class:`NoiseEvidence`) of a noisy frame. The window-averaged table
    noise is measured like the raw one, on the same strided sample of the points near the table."""
    sigma = noise.sigma
    height_d = height / np.maximum(noise.gain, MIN_GAIN)
    margin = np.maximum(config.above_plane_margin, config.noise_margin_sigmas * sigma * noise.gain)
    mean_d = window_mean(height_d, flat_idx, shape, config.core_window)
    near_table = np.abs(height_d) < 3.0 * sigma
    sampled = mean_d[:: noise.stride][near_table[:: noise.stride]]
    sigma_mean = table_noise_sigma(sampled) if len(sampled) >= 50 else sigma
    return NoiseEvidence(
        sigma=sigma,
        height=height_d,
        window_mean=mean_d,
        near_table=near_table,
        core_strict=max(config.above_plane_margin, config.core_sigmas * sigma_mean),
        core_lenient=max(config.above_plane_margin, 0.5 * config.core_sigmas * sigma_mean),
        margin=margin,
    )


def near_core(
    evidence: NoiseEvidence, flat_idx: npt.NDArray[np.int64], shape: tuple[int, int], config: ProposalConfig
) -> npt.NDArray[np.bool_]:
    """Per point, whether it lies within 3 pixels of a core pixel: one whose window-averaged height
    clears the lenient core threshold, or (thin objects) whose raw height clears ``core_sigmas``
    sigmas. Hysteresis: a point above the margin counts only near a core, which removes most bumps of
    the noise before clustering (:func:`~perception.proposals.noise_clusters.drop_noise_clusters`
    removes the rest)."""
    h, w = shape
    seed = np.zeros(h * w, np.uint8)
    seed[flat_idx[(evidence.window_mean > evidence.core_lenient) | (evidence.height > config.core_sigmas * evidence.sigma)]] = 1
    near_seed = cv2.dilate(seed.reshape(h, w), np.ones((7, 7), np.uint8)).ravel() > 0
    return near_seed[flat_idx]


def smooth_object_depth(
    depth: npt.NDArray[np.floating],
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    labels_full: npt.NDArray[np.int64],
    camera: npt.NDArray[np.float64],
    shape: tuple[int, int],
    config: ProposalConfig,
) -> None:
    """Noisy frames: move (in place) each object point along its ray to the mean depth of its
    object's pixels in an ``object_smoothing`` window (the object's own pixels only, so the table
    around it does not bleed in); a pixel that differs from that mean by more than
    ``SMOOTHING_MAX_STEP`` (a real edge inside the object) keeps its depth."""
    h, w = shape
    k = max(3, int(config.object_smoothing) | 1)
    pad = k // 2 + 1
    z_all = np.asarray(depth, dtype=np.float32)
    for lab in present_labels(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        vv, uu = np.divmod(flat_idx[sel], w)
        v0, v1 = max(0, int(vv.min()) - pad), min(h, int(vv.max()) + pad + 1)
        u0, u1 = max(0, int(uu.min()) - pad), min(w, int(uu.max()) + pad + 1)
        m = np.zeros((v1 - v0, u1 - u0), np.float64)
        m[vv - v0, uu - u0] = 1.0
        z = np.where(m > 0, z_all[v0:v1, u0:u1], 0.0).astype(np.float64)
        z_p = z[vv - v0, uu - u0]
        num = cv2.blur(z, (k, k), borderType=cv2.BORDER_CONSTANT)
        den = cv2.blur(m, (k, k), borderType=cv2.BORDER_CONSTANT)
        z_s = (num / np.maximum(den, 1e-9))[vv - v0, uu - u0]
        ok = (np.abs(z_s - z_p) < SMOOTHING_MAX_STEP) & (z_p > 0)
        factor = np.where(ok, z_s / np.maximum(z_p, 1e-6), 1.0)
        pts[sel] = (pts[sel] - camera) * factor[:, None] + camera
