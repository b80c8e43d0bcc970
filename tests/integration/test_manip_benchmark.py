"""The pick benchmark's harness: scene choice, the JSON it writes, and the planners it compares."""

from __future__ import annotations

import json

import pytest

from benchmarks import pick
from sim import CATALOG


def test_k1_scenes_cover_every_graspable_entry_once():
    specs = pick.scene_specs(110, 7000, 1)
    names = [s.entries[0] for s in specs]
    graspable = {e.name for e in CATALOG if e.graspable}
    assert len(graspable) == 110 and set(names) == graspable
    assert [s.seed for s in specs] == list(range(7000, 7110))
    k6 = pick.scene_specs(3, 9000, 6)
    assert all(s.num_objects == 6 and s.graspable_only for s in k6)


def test_choose_skips_refused_and_low_scores():
    from manipulation import GraspCandidate
    import numpy as np

    refused = GraspCandidate(np.eye(4), 0.05, "top", 0.9, refusal="too wide")
    low = GraspCandidate(np.eye(4), 0.05, "top", 0.2)
    ok = GraspCandidate(np.eye(4), 0.05, "top", 0.6)
    assert pick.choose([refused, low, ok], 0.3) is ok
    assert pick.choose([refused, low], 0.3) is None


@pytest.mark.slow
def test_one_scene_all_fields(tmp_path):
    out = tmp_path / "r.json"
    assert pick.main(["--scenes", "1", "--seed", "7003", "--objects", "1", "--planner", "ours,heuristic",
                      "--json", str(out), "--trials"]) == 0
    data = json.loads(out.read_text())
    assert data["objects"] == 1 and len(data["trials"]) == 2
    ours, heuristic = data["results"]
    for r in (ours, heuristic):
        for key in ("pick_success_rate", "grasp_success_rate", "per_category", "failures_by_kind",
                    "failures_by_phase", "plan_ms_median", "sim_seconds_per_pick"):
            assert key in r
        assert r["available"] is True and r["picks"] == 1
    assert ours["pick_success_rate"] == 1.0
