"""Calibrated scores of the embedded model: the query against concrete alternatives."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import numpy as np
import pytest

from perception.models.embedded import expected_truth, query_truth, softmax


def test_expected_truth_math():
    # Three classes on orthogonal axes; crop 0 sits on class 0, crop 1 on class 1.
    class_emb = np.eye(3, 4, dtype=np.float32)
    crops = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], np.float32)
    agreement = np.array([0.9, 0.5, 0.88])  # the query fits classes 0 and 2, not 1
    t = query_truth(agreement, tau=20.0)
    assert t[0] == pytest.approx(1.0) and t[2] > 0.6 and t[1] < 1e-3
    s = expected_truth(crops, class_emb, t, scale=30.0)
    assert s.shape == (2,)
    assert s[0] > 0.99 and s[1] < 0.01
    assert np.all((s >= 0) & (s <= 1))
    assert expected_truth(np.zeros((0, 4), np.float32), class_emb, t, 30.0).shape == (0,)
    np.testing.assert_allclose(softmax(np.array([[0.0, 0.0]])), [[0.5, 0.5]])


ENTRIES = ("red_cube_medium", "blue_cube_medium", "red_ball_medium", "white_mug_large", "green_cylinder_medium")


@pytest.fixture(scope="module")
def sim_scene():
    from sim import SceneSpec, SimWorld

    world = SimWorld(SceneSpec(seed=7, entries=ENTRIES))
    try:
        frame = world.render()
        objects = list(world.objects)
    finally:
        world.close()
    return frame, objects


@pytest.fixture(scope="module")
def scored(sim_scene):
    from perception import Detector
    from perception.models.embedded import EmbeddedEncoder

    frame, objects = sim_scene
    enc = EmbeddedEncoder()
    det = Detector(enc)
    prepared = det.prepare(frame)
    pset, emb = prepared.proposals, prepared.features
    seg = frame.segmentation
    # Proposal index of each catalog entry (mask IoU >= 0.5 with its ground truth).
    where = {}
    for o in objects:
        gt = seg == o.object_id
        ious = [np.logical_and(p.mask, gt).sum() / np.logical_or(p.mask, gt).sum() for p in pset.proposals]
        assert max(ious) >= 0.5, f"no proposal for {o.entry.name}"
        where[o.entry.name] = int(np.argmax(ious))
    return enc, det, frame, emb, where


def test_colour_words_are_split_from_the_query():
    from core.vocabulary import names_a_category, split_colour_words

    assert split_colour_words("the violet dice") == (frozenset({"purple"}), "the dice")
    assert split_colour_words("Grey mug") == (frozenset({"gray"}), "mug")
    assert split_colour_words("red or blue cube") == (frozenset({"red", "blue"}), "or cube")
    assert split_colour_words("cube") == (frozenset(), "cube")
    assert split_colour_words("redwood block") == (frozenset(), "redwood block")  # whole words only
    assert not names_a_category(split_colour_words("the red one")[1])
    assert names_a_category(split_colour_words("the red dice")[1])


@pytest.fixture(params=["joint", "factorised"])
def mode_scored(request, scored):
    enc = scored[0]
    before = enc.calibration_mode
    enc.calibration_mode = request.param
    yield scored
    enc.calibration_mode = before


@pytest.mark.slow
def test_factorised_truth_reads_colour_words_exactly(scored):
    enc, _det, _frame, emb, where = scored
    th = enc.default_threshold
    truth = enc.query_truth("the red one", mode="factorised")
    labels = enc.class_labels
    assert truth[labels.index("red duck")] == 1.0 and truth[labels.index("blue duck")] == 0.0
    assert truth[labels.index("table")] == 0.0
    before = enc.calibration_mode
    enc.calibration_mode = "factorised"
    try:
        s = enc.calibrated_scores(emb, "the red one")
        assert s[where["red_cube_medium"]] >= th and s[where["red_ball_medium"]] >= th
        assert s[where["blue_cube_medium"]] < th and s[where["green_cylinder_medium"]] < th
        # A colour the scene lacks, on a category it has: nothing clears the threshold.
        assert enc.calibrated_scores(emb, "yellow cube").max() < th
    finally:
        enc.calibration_mode = before


@pytest.mark.slow
def test_red_cube_query_beats_alternatives_on_the_red_cube(mode_scored):
    enc, det, frame, emb, where = mode_scored
    red, blue = where["red_cube_medium"], where["blue_cube_medium"]
    s_red = enc.calibrated_scores(emb, "red cube")
    s_blue = enc.calibrated_scores(emb, "blue cube")
    th = enc.default_threshold
    # On the red cube, "red cube" wins over the concrete alternative "blue cube"...
    assert s_red[red] >= th > s_blue[red]
    assert s_red[red] > s_blue[red] + 0.5
    # ...and the blue cube is rejected for "red cube" while accepted for "blue cube".
    assert s_red[blue] < th <= s_blue[blue]
    assert int(np.argmax(s_red)) == red
    # A category query accepts both cubes; a colour query the red things.
    s_cube = enc.calibrated_scores(emb, "cube")
    assert s_cube[red] >= th and s_cube[blue] >= th
    assert s_cube[where["red_ball_medium"]] < th
    # Absent objects score low everywhere.
    for absent in ("yellow duck", "black domino", "brown teddy bear"):
        assert enc.calibrated_scores(emb, absent).max() < th, absent
    # The detector uses the calibrated score and the encoder's threshold.
    best = det.detect(frame, "the red cube").best
    assert best is not None and best.proposal.proposal_id == det.prepare(frame).proposals.proposals[red].proposal_id
    assert det.detect(frame, "yellow duck").best is None


def test_neutral_view_repaints_inside_the_mask_with_the_crops_own_shading():
    from perception.models.embedded import neutral_view

    rgb = np.zeros((2, 8, 8, 3), np.uint8)
    rgb[...] = (30, 40, 50)  # background
    mask = np.zeros((2, 8, 8), bool)
    mask[:, 2:6, 2:6] = True
    rgb[0][mask[0]] = (200, 20, 20)  # a red object...
    rgb[0, 2, 2] = (100, 10, 10)  # ...with one pixel in shadow (half as bright)
    rgb[1][mask[1]] = (20, 20, 200)  # a blue one, flat
    gray = (0.43, 0.43, 0.43)
    out = neutral_view(rgb, mask, gray)
    assert np.array_equal(out[~mask], rgb[~mask])
    # Both objects become the same gray at their median brightness; the shadow stays half as bright.
    assert np.allclose(out[0, 3, 3], 0.43 * 255, atol=1) and np.allclose(out[1, 3, 3], 0.43 * 255, atol=1)
    assert np.allclose(out[0, 2, 2], 0.43 * 255 / 2, atol=1.5)
    assert neutral_view(rgb[:0], mask[:0], gray).shape == (0, 8, 8, 3)


def test_factorised_posterior_takes_colour_from_the_crop_and_category_from_its_neutral_view():
    from perception.models.embedded import factorised_posterior

    colors = ["yellow", "yellow", "white", "white", None]
    cats = ["domino", "jenga block", "domino", "jenga block", None]
    objects = np.array([True, True, True, True, False])
    # The crop alone: "yellow domino" (a yellow jenga block never seen in training gets vetoed).
    p = np.array([[0.85, 0.0, 0.0, 0.05, 0.10]])
    # Its gray repaint: a jenga block (as gray, colour says nothing).
    p_neutral = np.array([[0.05, 0.90, 0.0, 0.0, 0.05]])
    out = factorised_posterior(p, p_neutral, objects, colors, cats)
    np.testing.assert_allclose(out.sum(axis=1), 1.0)
    assert out[0, 4] == pytest.approx(0.10)  # background mass unchanged
    assert int(np.argmax(out[0, :4])) == 1  # yellow jenga block
    assert out[0, 1] == pytest.approx(0.9 * (0.85 / 0.9) * (0.9 / 0.95))
