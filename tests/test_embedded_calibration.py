"""Calibrated scores of the embedded model: the query against concrete alternatives."""

from __future__ import annotations

import os

os.environ["HF_HUB_OFFLINE"] = "1"

import numpy as np
import pytest

from perception.embedded import expected_truth, query_truth, softmax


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
    assert np.all((0 <= s) & (s <= 1))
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
    from perception.embedded import EmbeddedEncoder

    frame, objects = sim_scene
    enc = EmbeddedEncoder()
    det = Detector(enc)
    pset, _crops, emb, _ = det.prepare(frame)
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
    from perception.vocabulary import names_a_category, split_colour_words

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
    assert best is not None and best.proposal.proposal_id == det.prepare(frame)[0].proposals[red].proposal_id
    assert det.detect(frame, "yellow duck").best is None
