"""The Contact-GraspNet integration checked on cgn-pytorch's own bundled scenes (``benchmarks.cgn_audit``):
the gripper-frame conversion against the labelled grasps, our ``predict`` against the package's own
``inference``, and predicted contacts landing on labelled contacts through our integration path."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

pytestmark = pytest.mark.skipif(importlib.util.find_spec("cgn_pytorch") is None,
                                reason="cgn-pytorch not installed (extra 'cgn')")

SCENE = "005274"
"""The bundled scene the slow checks run on (the old ball query scored 0.0 top-10 on it)."""


@pytest.fixture(scope="module")
def planner():
    from baselines.contact_graspnet import ContactGraspNetPlanner

    p = ContactGraspNetPlanner()
    ok, why = p.available()
    assert ok, why
    return p


@pytest.fixture(scope="module")
def scene():
    from benchmarks.cgn_audit import Scene, bundled_scenes

    paths = {p.stem: p for p in bundled_scenes()}
    assert SCENE in paths, f"cgn-pytorch ships {sorted(paths)}"
    return Scene(paths[SCENE])


def test_three_scenes_ship_with_labels():
    from benchmarks.cgn_audit import Scene, bundled_scenes

    paths = bundled_scenes()
    assert len(paths) == 3
    for path in paths:
        s = Scene(path)
        assert s.cloud.shape == (20000, 3) and s.target_mask.sum() > 1000
        np.testing.assert_allclose(s.cloud.mean(axis=0), 0.0, atol=1e-5)  # mean-subtracted, as the network takes it
        assert len(s.contacts) == len(s.poses) == len(s.widths)


def test_gripper_frame_conversion_matches_the_labelled_grasps():
    """``to_gripper_frame`` of every labelled pose: origin at the midpoint of its two contacts, +Z its
    approach, +Y its baseline (what the project's gripper frame means)."""
    from benchmarks.cgn_audit import Scene, bundled_scenes, conversion_check

    for path in bundled_scenes():
        check = conversion_check(Scene(path))
        assert check["origin_to_contact_midpoint_median_m"] < 0.002, (path.stem, check)
        assert check["along_baseline_median_m"] < 0.002, (path.stem, check)
        assert check["approach_cos_min"] > 0.9999, (path.stem, check)


@pytest.mark.slow
def test_predicted_contacts_land_on_labelled_contacts(planner, scene):
    """Our integration path (target + scene through ``predict_target``): the top predicted contacts
    lie within 5 mm of a labelled contact far above chance, and the top grasps match labelled ones;
    the old ball query (nearest 64) did not."""
    from benchmarks.cgn_audit import audit_target

    after = audit_target(planner, scene, "after", 0.005)
    assert after["contact_hit"]["top10"] >= 0.6, after
    assert after["contact_hit"]["top10"] >= after["contact_hit"]["all"] + 0.3, after
    assert after["grasp_match"]["top10"] >= 0.6, after
    before = audit_target(planner, scene, "before", 0.005)
    assert before["contact_hit"]["top10"] <= 0.3, before


@pytest.mark.slow
def test_our_predict_gives_the_packages_own_inference(planner, scene):
    from benchmarks.cgn_audit import audit_whole_cloud

    out = audit_whole_cloud(planner, scene, "after", 0.005)
    assert out["ours"]["same_grasps_as_reference"], out
    assert out["reference"]["grasp_match"]["top10"] >= 0.6, out
