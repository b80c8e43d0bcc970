"""Exposure and white balance read from the table: a camera's gain and colour cast undone before encoding.

The embedded model and the measured colour names (``perception.detector.measured_colour_posterior``) read
absolute colours, learnt under the training cameras' exposure and light. A darker sensor, a warmer light
or a lamp from another side shifts every pixel and the colour names with it. The table is the one large
surface every frame shows, and the proposals already find it (``ProposalSet.table_rgb``), so it is the
grey card: each channel is scaled so the table reads as it did in training (the weights store that
colour as ``support_rgb``, measured by ``python -m training.embedded.support_reference``).

Geometry, masks and the image the operator sees are unaffected; the crops the encoder embeds and the
proposals' colours are corrected. Gains within :data:`GAIN_DEADBAND` of 1 leave the frame as it is (the
training views' own light varies by that much), and gains are bounded by :data:`GAIN_LIMITS` so a
frame whose "table" is something else cannot be pushed to white or black.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal

GAIN_LIMITS: tuple[float, float] = (0.25, 4.0)
"""The smallest and largest per-channel gain applied."""

GAIN_DEADBAND = 0.03
"""Gains this close to 1 in every channel are not applied."""

RGB = tuple[float, float, float]


def support_reference(config: object) -> RGB | None:
    """The table's colour (0-255) under the training cameras that a model's config stores as
    ``support_rgb``; None when it stores none (weights measured before it existed). ValueError when the
    value is not three positive numbers: a broken config is said, not silently ignored."""
    value = config.get("support_rgb") if isinstance(config, dict) else None
    if value is None:
        return None
    try:
        rgb = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        rgb = ()
    if len(rgb) != 3 or not all(np.isfinite(v) and v > 0 for v in rgb):
        raise ValueError(f"the model's support_rgb must be three positive numbers (0-255), not {value!r}")
    return (rgb[0], rgb[1], rgb[2])


def table_gains(table_rgb: RGB | None, reference: RGB | None) -> npt.NDArray[np.float64] | None:
    """Per-channel gains that make ``table_rgb`` read as ``reference`` (bounded by :data:`GAIN_LIMITS`),
    or None when either is unknown or every gain is within :data:`GAIN_DEADBAND` of 1."""
    if table_rgb is None or reference is None:
        return None
    seen = np.maximum(np.asarray(table_rgb, dtype=np.float64), 1.0)
    gains = np.clip(np.asarray(reference, dtype=np.float64) / seen, *GAIN_LIMITS)
    if np.all(np.abs(gains - 1.0) <= GAIN_DEADBAND):
        return None
    return gains


def apply_gains(rgb: npt.NDArray[np.uint8], gains: npt.NDArray[np.float64]) -> npt.NDArray[np.uint8]:
    """``rgb`` (..., 3) uint8 with each channel scaled by its gain, rounded and clipped to 0-255."""
    scaled = np.asarray(rgb, dtype=np.float32) * gains.astype(np.float32)
    return np.clip(np.rint(scaled), 0, 255).astype(np.uint8)


def balanced_proposals(proposals: list[ObjectProposal], gains: npt.NDArray[np.float64]) -> list[ObjectProposal]:
    """The proposals with their colours scaled by ``gains`` (geometry and masks unchanged)."""
    return [replace(p, colors=apply_gains(p.colors, gains)) for p in proposals]
