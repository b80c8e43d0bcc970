"""The pick benchmark's harness: scene choice, the JSON it writes, and the planners it compares."""

from __future__ import annotations

import json

import pytest

from benchmarks import pick
from sim import CATALOG


def test_k1_scenes_cover_every_graspable_entry_once():
    specs = pick.scene_specs(110, 7000, 1)
    names = [s.entries[0] if s.entries else None for s in specs]
    graspable = {e.name for e in CATALOG if e.graspable}
    assert len(graspable) == 110 and set(names) == graspable
    assert [s.seed for s in specs] == list(range(7000, 7110))
    k6 = pick.scene_specs(3, 9000, 6)
    assert all(s.num_objects == 6 and s.graspable_only for s in k6)


def test_choose_skips_refused_and_low_scores():
    import numpy as np

    from manipulation import GraspCandidate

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


def test_planner_names_are_one_fixed_set():
    assert set(pick.PLANNERS) == set(pick.PLANNER_FNS)
    assert pick.parse_planners("ours, heuristic_checked,") == ["ours", "heuristic_checked"]
    with pytest.raises(SystemExit, match="unknown planner 'nope'"):
        pick.parse_planners("ours,nope")


@pytest.mark.slow
def test_plan_only_times_each_planner(tmp_path):
    out = tmp_path / "t.json"
    assert pick.main(["--scenes", "1", "--seed", "7003", "--objects", "1", "--planner", "ours,heuristic_checked",
                      "--plan-only", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert [r["planner"] for r in data["results"]] == ["ours", "heuristic_checked"]
    assert all(r["plans"] == 3 and r["plan_ms_min"] > 0 for r in data["results"])
