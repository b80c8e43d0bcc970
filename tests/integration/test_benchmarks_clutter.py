"""The clutter-removal benchmark: the free Panda hand, the protocol's rules (a round ends after 2
consecutive failures, a failed grasp is never repeated, no grasp ends a round), the JSON it writes, and
the same results with 1 and 2 Ray workers."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks import clutter, clutter_summary, clutter_targets
from benchmarks.runner import RAY_PIN, ray_available
from core.grasp import SAME_GRASP_M, GraspCandidate
from pipeline import GraspTarget
from pipeline.declutter import ClearingPolicy
from sim import SceneSpec, SimWorld, find_entries
from sim.floating_hand import PREGRASP_BACKOFF_M, execute_floating, is_removed, remove_object, retreat_pose
from tests.support.poses import top_down

TINY = clutter.ClutterConfig(scenario="pile", object_set="random", split="dev", objects=3, depth_noise="none",
                             targets="proposals", hand="floating")


@pytest.fixture()
def cube_world():
    name = sorted(e.name for e in find_entries(category="cube", graspable=True))[0]
    world = SimWorld(SceneSpec(seed=3, entries=(name,)), use_egl=False)
    try:
        yield world
    finally:
        world.close()


# ----------------------------------------------------------------------------------------- the free hand
def test_floating_hand_lifts_an_easy_object(cube_world: SimWorld) -> None:
    lo, hi = cube_world.object_aabb(0)
    c = (lo + hi) / 2.0
    yaw = float(np.arctan2(cube_world.objects[0].pose[1, 0], cube_world.objects[0].pose[0, 0]))
    t0 = cube_world.sim_time_s
    out, held = execute_floating(cube_world, top_down(c[0], c[1], hi[2] - 0.02, yaw))
    assert out.success and held == 0, out
    assert out.failure is None and out.opening_m > 0.1 * 0.08
    assert cube_world.sim_time_s > t0  # physics ran through the world's clock
    # the hand is gone and the cube falls back; the protocol then removes a grasped object
    remove_object(cube_world, 0)
    assert is_removed(cube_world, 0)
    seg = cube_world.render().segmentation
    assert seg is not None and not (seg == 0).any()


def test_floating_hand_failures(cube_world: SimWorld) -> None:
    lo, hi = cube_world.object_aabb(0)
    c = (lo + hi) / 2.0
    before = cube_world.object_pose(0)
    # a side grasp whose pre-grasp pose puts the palm inside the cube: fails there, moves nothing
    side = np.eye(4)
    side[:3, :3] = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # approach -x
    side[:3, 3] = [c[0] - 0.12 + PREGRASP_BACKOFF_M, c[1], c[2]]
    out, held = execute_floating(cube_world, side)
    assert not out.success and out.failure == "collision_at_pregrasp" and out.failed_phase == "pregrasp"
    assert held is None and out.steps == 0
    assert np.allclose(cube_world.object_pose(0), before)
    # high above the cube the fingers close on nothing
    out, held = execute_floating(cube_world, top_down(c[0], c[1], hi[2] + 0.15))
    assert out.failure == "nothing_grasped" and held is None


def test_retreat_is_straight_up_for_side_grasps() -> None:
    top = top_down(0.5, 0.0, 0.05)
    assert np.allclose(retreat_pose(top)[:3, 3], [0.5, 0.0, 0.15])
    side = np.eye(4)
    side[:3, :3] = np.column_stack([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    side[:3, 3] = [0.5, 0.0, 0.05]
    assert np.allclose(retreat_pose(side)[:3, 3], [0.5, 0.0, 0.15])  # 90 deg from vertical: up
    tilted = top_down(0.5, 0.0, 0.05)
    tilt = np.radians(45.0)
    tilted[:3, :3] = np.array([[np.cos(tilt), 0, np.sin(tilt)], [0, 1, 0], [-np.sin(tilt), 0, np.cos(tilt)]]) @ tilted[:3, :3]
    back = retreat_pose(tilted)[:3, 3] - tilted[:3, 3]
    assert np.allclose(back, -tilted[:3, 2] * 0.10)  # 45 deg: back along the approach


# ----------------------------------------------------------------------------------------- protocol rules
def test_rounds_choose_through_the_clearing_policy() -> None:
    """The benchmark's offers go through the pipeline's clearing policy: best score first, a failed
    grasp never offered again (the rules themselves: tests/unit/test_pipeline_declutter.py)."""
    policy = ClearingPolicy()
    offers = [clutter.Offer(GraspCandidate(top_down(0.5, 0.0, 0.05), 0.05, "top", s), 0) for s in (0.5, 0.9)]
    assert policy.choose(offers, lambda o: o.grasp) is offers[1]
    offers.append(clutter.Offer(GraspCandidate(top_down(0.6, 0.0, 0.05), 0.05, "top", 0.4), 1))
    policy.record(False, offers[1].grasp)
    assert policy.choose(offers, lambda o: o.grasp) is offers[2]
    assert policy.choose(offers[:2], lambda o: o.grasp) is None


def _round_log(seed: int, successes: int, executed: int) -> dict[str, Any]:
    attempts = [{"index": i, "success": i < successes, "failure": None if i < successes else "slipped_on_lift",
                 "phase": None if i < successes else "lift", "grasp": f"g{i}", "ms": {"plan": 1.0}, "query": None,
                 "reason": "x"} for i in range(executed)]
    return {"planner": "ours", "seed": seed, "objects": 5, "attempts": attempts, "executed": executed,
            "successes": successes, "left_on_table": [], "removed_outside_workspace": [], "end": "table_clear",
            "queries": [], "wall_s": 1.0}


def test_seed_sets_report_each_set_and_their_spread() -> None:
    # two sets of two rounds: set 0 (seeds 10-11) 10 of 10 picks, set 1 (seeds 12-13) 8 of 10
    logs = [_round_log(10, 5, 5), _round_log(11, 5, 5), _round_log(12, 4, 5), _round_log(13, 4, 5)]
    out = clutter_summary.seed_set_spread(logs, "ours", [(10, 11), (12, 13)])
    assert [s["seeds"] for s in out["per_set"]] == [[10, 11], [12, 13]]
    assert [s["gsr"] for s in out["per_set"]] == [1.0, 0.8] and [s["dr"] for s in out["per_set"]] == [1.0, 0.8]
    assert out["gsr_mean"] == pytest.approx(0.9) and out["gsr_std"] == pytest.approx(0.1)
    compact = clutter_summary.compact_round_log(logs[2])
    assert compact["attempts"][0] == {"index": 0, "success": True, "grasp": "g0"}
    assert compact["attempts"][4] == logs[2]["attempts"][4]  # a failed attempt keeps everything


def test_seed_sets_and_rounds_must_be_positive(capsys: pytest.CaptureFixture[str]) -> None:
    for flags in (["--seed-sets", "0"], ["--rounds", "0"]):
        with pytest.raises(SystemExit) as exc:
            clutter.main(flags)
        assert exc.value.code == 2
        assert "must be at least 1" in capsys.readouterr().err


def test_unique_best_needs_a_margin() -> None:
    assert clutter_targets.unique_best({1: 0.10, 2: 0.05}, 0.03) == 1
    assert clutter_targets.unique_best({1: 0.10, 2: 0.08}, 0.03) is None
    assert clutter_targets.unique_best({1: 3.0, 2: 1.0}, 1.5, ratio=True) == 1
    assert clutter_targets.unique_best({1: 3.0, 2: 2.5}, 1.5, ratio=True) is None
    assert clutter_targets.unique_best({7: 1.0}, 0.03) == 7
    assert clutter_targets.unique_best({}, 0.03) is None


def _always_miss(ctx: clutter.PlanContext, targets: list[GraspTarget]) -> list[clutter.Offer]:
    """Grasps 20 cm above each target, best first: the fingers always close on nothing."""
    offers = []
    for k, t in enumerate(targets):
        c = t.object_points.mean(axis=0)
        for j in range(3):
            pose = top_down(float(c[0]) + 0.03 * j, float(c[1]), 0.25)
            offers.append(clutter.Offer(GraspCandidate(pose, 0.05, "top", 0.9 - 0.1 * j - 0.01 * k), k))
    return offers


def _offer_nothing(ctx: clutter.PlanContext, targets: list[GraspTarget]) -> list[clutter.Offer]:
    return []


def test_round_ends_after_two_consecutive_failures_without_repeating_a_grasp(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(clutter.PLANNER_FNS, "miss", _always_miss)
    log = clutter.run_round(clutter.RoundItem(TINY, "miss", 0, 300))
    assert log["end"] == "consecutive_failures"
    attempts = log["attempts"]
    assert len(attempts) == 2 and log["successes"] == 0 and log["executed"] == 2
    assert all(a["failure"] == "nothing_grasped" and a["executed"] for a in attempts)
    first, second = (np.array(a["grasp_position"]) for a in attempts)
    assert np.linalg.norm(first - second) > SAME_GRASP_M  # the failed grasp was not repeated
    three = clutter.run_round(clutter.RoundItem(clutter.ClutterConfig(**{**TINY.__dict__, "max_failures": 3}),
                                                "miss", 0, 300))
    assert len(three["attempts"]) == 3 and three["end"] == "consecutive_failures"


def test_no_grasp_ends_the_round(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(clutter.PLANNER_FNS, "nothing", _offer_nothing)
    log = clutter.run_round(clutter.RoundItem(TINY, "nothing", 0, 300))
    assert log["end"] == "no_grasp" and log["attempts"] == [] and log["successes"] == 0
    assert len(log["left_on_table"]) == log["objects"] >= 1


def test_smoke_json_schema_and_our_planner_clears_a_noise_free_pile(tmp_path: Path) -> None:
    out = tmp_path / "clutter.json"
    assert clutter.main(["--scenario", "pile", "--object-set", "random", "--split", "dev", "--objects", "3",
                         "--rounds", "1", "--seed", "300", "--depth-noise", "none", "--planner", "ours,heuristic",
                         "--hand", "floating", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    for key in ("command", "config", "results", "round_logs", "rounds_per_minute", "load_average_start",
                "load_average_end", "runner", "protocol_differences", "wall_seconds"):
        assert key in data
    assert data["config"]["split"] == "dev" and data["runner"]["backend"] == "in-process"
    assert [r["planner"] for r in data["results"]] == ["ours", "heuristic"]
    for r in data["results"]:
        for key in ("gsr", "dr", "attempts", "executed", "successes", "objects", "rounds_cleared", "end_reasons",
                    "failures_by_kind", "failures_by_phase", "plan_ms_median", "plan_ms_p90"):
            assert key in r
        assert r["available"] is True and r["rounds"] == 1
        rounds = [g for g in data["round_logs"] if g["planner"] == r["planner"]]
        assert r["successes"] == sum(g["successes"] for g in rounds)
        assert r["dr"] == r["successes"] / r["objects"]
        for g in rounds:
            assert g["end"] in ("table_clear", "no_grasp", "no_target", "consecutive_failures", "attempt_limit")
            assert all(set(a["ms"]) <= {"perceive", "plan", "execute"} for a in g["attempts"])
    ours = data["results"][0]
    assert ours["dr"] >= 2 / 3  # a noise-free 3-object pile: ours clears it (measured 3/3)


def test_held_out_by_default_and_dev_only_when_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[clutter.ClutterConfig] = []

    def fake_run(config, planners, rounds, seed, **_):
        seen.append(config)
        return {"results": [], "rounds_per_minute": None, "load_average_end": [0.0, 0.0, 0.0]}

    monkeypatch.setattr(clutter, "run_benchmark", fake_run)
    clutter.main(["--object-set", "random", "--rounds", "1"])
    clutter.main(["--object-set", "random", "--split", "dev", "--rounds", "1"])
    assert [c.split for c in seen] == ["heldout", "dev"]
    assert seen[0].scene_spec(5).random_ids == "heldout"
    with pytest.raises(SystemExit):
        clutter.main(["--object-set", "catalog", "--split", "dev"])


@pytest.mark.slow  # a local Ray cluster plus 4 small rounds twice
def test_one_and_two_ray_workers_give_identical_results() -> None:
    """Ground-truth targets: the proposals' table plane (Open3D's RANSAC with early termination) is not
    repeatable from run to run even in one process, which would hide what this test is about."""
    if not ray_available():
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"ray is not installed; CI must install it ({RAY_PIN})")
        pytest.skip(f"ray is not installed here ({RAY_PIN})")
    config = clutter.ClutterConfig(**{**TINY.__dict__, "depth_noise": "dex", "targets": "gt"})
    one = clutter.run_benchmark(config, ["ours", "heuristic"], 2, 500, workers=1, progress=False)
    two = clutter.run_benchmark(config, ["ours", "heuristic"], 2, 500, workers=2, progress=False)
    assert one["runner"]["backend"] == "in-process" and two["runner"]["backend"] == "ray"
    assert two["runner"]["node_addresses"] == ["127.0.0.1"]
    assert clutter_summary.strip_timings(one["round_logs"]) == clutter_summary.strip_timings(two["round_logs"])
    assert clutter_summary.strip_timings(one["results"]) == clutter_summary.strip_timings(two["results"])
    assert sum(r["executed"] for r in one["round_logs"]) >= 4  # the rounds did something


def test_generated_queries_name_exactly_one_present_object() -> None:
    with SimWorld(TINY.scene_spec(301), camera=TINY.camera(301), use_egl=False) as world:
        frame = world.capture()
        present = [o.object_id for o in world.objects]
        options = clutter_targets.query_options(world, present, frame, clutter_targets.QUERY_KINDS)
        assert options and {q.object_id for q in options} <= set(present)
        colors = [world.objects[i].entry.color for i in present]
        for q in options:
            assert q.kind in clutter_targets.QUERY_KINDS and q.text.startswith("the ")
            if q.kind == "color":
                assert colors.count(world.objects[q.object_id].entry.color) == 1
        assert len({(q.kind, q.object_id) for q in options}) == len(options)
        # one object left: every superlative names it
        alone = clutter_targets.query_options(world, present[:1], frame, ("largest", "topmost"))
        assert [q.object_id for q in alone] == [present[0], present[0]]
