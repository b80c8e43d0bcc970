"""One physics pick per catalog category with the planner the console uses: the object's cloud from
the rendered frame (ground-truth mask), the scene cloud with fixtures masked, plan_grasps with the
arm's reachability, the top grasp through make_pick_plan, executed and judged by pybullet."""

from __future__ import annotations

import pytest

from benchmarks.pick import frame_clouds, plan_input
from manipulation import make_pick_plan, plan_grasps
from sim import CATALOG, SceneSpec, SimWorld
from sim.catalog import CATEGORIES

# the first graspable entry of every category (a large one where there is one: the harder grasp)
ENTRIES = {}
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
        frame = w.render()
        points, seg = frame_clouds(frame, w.fixture_boxes())
        inp = plan_input(w, frame, points, seg, 0, 0)
        grasps = plan_grasps(inp.object_points, inp.scene_points, inp.table_height,
                             reachability=inp.reachability, object_id=0, viewpoint=inp.camera_position)
        best = grasps[0]
        assert best.valid, best.summary()
        out = w.execute_on_object(make_pick_plan(best, w.place_position()), 0)
        assert out.success, f"{name}: {out.failed_phase} / {out.failure}: {out.reason} ({best.summary()})"
        assert out.failure is None and w.tray.contains_xy(out.object_final_position)
    finally:
        w.close()
