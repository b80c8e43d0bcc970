"""Exposure and white balance from the table: the table's colour is measured, the gains undo a darker or
tinted sensor, and the detector embeds a dim frame as it embeds the same frame at the trained exposure."""

from __future__ import annotations

import re

import numpy as np
import pytest

from core.frames import RGBDFrame
from perception import Detector, depth_to_points, propose_objects
from perception.models.embedded import EmbeddedEncoder
from perception.white_balance import (
    GAIN_DEADBAND,
    GAIN_LIMITS,
    apply_gains,
    support_reference,
    table_gains,
)
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import render_scene

SCENE = [
    Obj.on_table("box", (-0.12, 0.0), (0.05, 0.05, 0.05), (200, 30, 30), yaw=0.3),
    Obj.on_table("sphere", (0.1, 0.05), (0.05, 0.05, 0.05), (30, 40, 200)),
    Obj.on_table("cylinder", (0.02, -0.1), (0.05, 0.05, 0.08), (220, 210, 40)),
]


def _scaled(frame: RGBDFrame, gain: tuple[float, float, float]) -> RGBDFrame:
    rgb = np.clip(np.rint(frame.rgb.astype(np.float64) * np.asarray(gain)), 0, 255).astype(np.uint8)
    return RGBDFrame(rgb, frame.depth, frame.intrinsics, frame.cam_to_world)


def test_the_table_colour_is_the_median_of_the_pixels_on_the_table_plane() -> None:
    frame, _ = render_scene(SCENE)
    pset = propose_objects(frame)
    pts, valid = depth_to_points(frame)
    on_table = valid & (np.abs(pts[..., 2]) < 1e-3)
    expected = np.median(frame.rgb[on_table].astype(np.float64), axis=0)
    assert pset.table_rgb is not None
    np.testing.assert_allclose(pset.table_rgb, expected, atol=1.0)
    darker = propose_objects(_scaled(frame, (0.5, 0.5, 0.5)))
    assert darker.table_rgb is not None
    np.testing.assert_allclose(darker.table_rgb, expected * 0.5, atol=1.0)


def test_gains_undo_an_exposure_and_a_tint() -> None:
    reference = (140.0, 120.0, 90.0)
    dim, warm = table_gains((70.0, 60.0, 45.0), reference), table_gains((154.0, 114.0, 67.5), reference)
    assert dim is not None and warm is not None
    np.testing.assert_allclose(dim, [2.0, 2.0, 2.0])
    np.testing.assert_allclose(warm, [140 / 154, 120 / 114, 90 / 67.5])


def test_no_gains_without_a_table_or_a_reference_or_within_the_deadband() -> None:
    reference = (140.0, 120.0, 90.0)
    assert table_gains(None, reference) is None
    assert table_gains((70.0, 60.0, 45.0), None) is None
    r, g, b = (v * (1.0 + 0.5 * GAIN_DEADBAND) for v in reference)
    assert table_gains((r, g, b), reference) is None


def test_gains_are_bounded() -> None:
    gains = table_gains((1.0, 255.0, 0.0), (200.0, 10.0, 100.0))
    assert gains is not None
    assert gains.min() >= GAIN_LIMITS[0] and gains.max() <= GAIN_LIMITS[1]
    np.testing.assert_array_equal(apply_gains(np.array([[200, 100, 10]], np.uint8), np.array([2.0, 0.5, 1.0])),
                                  [[255, 50, 10]])


def test_weights_without_a_reference_have_none() -> None:
    assert support_reference(None) is None
    assert support_reference({"palette": {}}) is None
    assert support_reference({"support_rgb": [140, 120.5, 90]}) == (140.0, 120.5, 90.0)


@pytest.mark.parametrize("bad", [[1, 2], [100, "x", 3], [100, 0, 90], [100, float("nan"), 90], 7])
def test_a_malformed_reference_is_refused_by_name(bad: object) -> None:
    with pytest.raises(ValueError, match="support_rgb"):
        support_reference({"support_rgb": bad})


def test_the_shipped_weights_carry_a_reference() -> None:
    encoder = EmbeddedEncoder()
    reference = support_reference(encoder.config)
    assert reference is not None and all(40.0 < v < 220.0 for v in reference)


def test_a_dim_frame_is_embedded_as_the_frame_at_the_trained_exposure() -> None:
    encoder = EmbeddedEncoder()
    reference = support_reference(encoder.config)
    assert reference is not None
    # the table rendered at the reference colour: the frame the weights expect
    grey = (150, 115, 80)
    probe = propose_objects(render_scene([], table_color=grey)[0]).table_rgb
    assert probe is not None
    shade = np.asarray(probe) / np.asarray(grey)  # the synthetic light's shading of the flat table
    r, g, b = (round(float(v)) for v in np.asarray(reference) / shade)
    bright, _ = render_scene(SCENE, table_color=(r, g, b))
    dim = _scaled(bright, (0.5, 0.5, 0.5))
    balanced, plain = Detector(encoder), Detector(encoder, white_balance=False)
    try:
        at_reference = balanced.prepare(bright)
        assert at_reference.white_balance_gains is None, "the trained exposure is left alone"
        corrected = balanced.prepare(dim)
        uncorrected = plain.prepare(dim)
        assert corrected.white_balance_gains is not None and uncorrected.white_balance_gains is None
        np.testing.assert_allclose(corrected.white_balance_gains, 2.0, atol=0.05)
        assert len(corrected.crops) == len(at_reference.crops) == len(SCENE)

        def similarity(a: np.ndarray, b: np.ndarray) -> float:
            return float(np.min(np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))))

        assert similarity(corrected.features, at_reference.features) > 0.99
        assert similarity(corrected.features, at_reference.features) > similarity(uncorrected.features, at_reference.features)
        for ours, theirs in zip(corrected.proposals.proposals, at_reference.proposals.proposals, strict=True):
            np.testing.assert_allclose(np.median(ours.colors, axis=0), np.median(theirs.colors, axis=0), atol=3.0)
        told = balanced.detect(dim, "the red box")
        assert told.white_balance_gains == corrected.white_balance_gains
        assert re.fullmatch(r"Exposure corrected from the table: gains r (1\.9\d|2\.0\d), g \S+, b \S+\.", told.white_balance_text())
        assert balanced.detect(bright, "the red box").white_balance_text() == ""
    finally:
        balanced.close()
        plain.close()
