"""One physics pick per catalog category through the console's pick pipeline: the object's cloud from
the rendered frame (ground-truth mask, ``PickPipeline.target_from_mask``: the scene cloud with the
fixtures masked), ``PickPipeline.plan`` (camera viewpoint, the arm's reachability), the top grasp
through ``make_plan``, executed on the mask and judged by pybullet."""

from __future__ import annotations

import pytest

from pipeline import PickPipeline
from sim import CATALOG, SceneSpec, SimWorld
from sim.catalog import CATEGORIES

# the first graspable entry of every category (a large one where there is one: the harder grasp)
ENTRIES: dict[str, str] = {}
for e in CATALOG:
    if e.graspable:
        ENTRIES.setdefault(e.category, e.name)


def test_every_category_has_a_graspable_entry():
    assert set(ENTRIES) == set(CATEGORIES)


@pytest.mark.slow
@pytest.mark.parametrize("category", sorted(ENTRIES))
def test_planned_pick_per_category(category: str) -> None:
    name = ENTRIES[category]
    # a neighbour close by, so the clearance check sees a real scene
    w = SimWorld(SceneSpec(seed=11, entries=(name, "green_box_small")), use_egl=False)
    try:
        pipeline = PickPipeline(w)
        frame = pipeline.observe()
        assert frame.segmentation is not None
        target = pipeline.target_from_mask(frame, frame.segmentation == 0)
        best = pipeline.plan(frame, target, object_id=0).candidates[0]
        assert best.valid, best.summary()
        out = pipeline.execute(pipeline.make_plan(best), target)
        assert out.success, f"{name}: {out.failed_phase} / {out.failure}: {out.reason} ({best.summary()})"
        assert out.failure is None and w.tray.contains_xy(out.object_final_position)
    finally:
        w.close()
