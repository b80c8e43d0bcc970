"""The table-clearing policy (pipeline.declutter): what counts as the same grasp, which offer is chosen,
and when a run ends. The console's "Clear the table" and the clutter benchmark both run it."""

from __future__ import annotations

import numpy as np
import pytest

from core.grasp import GraspCandidate, same_grasp
from pipeline.declutter import ClearingPolicy
from tests.support.poses import top_down


def grasp(x: float, score: float, yaw: float = 0.0) -> GraspCandidate:
    return GraspCandidate(top_down(x, 0.0, 0.05, yaw), 0.05, "top", score)


def itself(offer: GraspCandidate) -> GraspCandidate:
    """An offer that is its grasp (the console's case; the benchmark's offers carry a target too)."""
    return offer


def test_same_grasp_is_place_and_orientation_either_way_round() -> None:
    a = top_down(0.5, 0.0, 0.05)
    assert same_grasp(a, top_down(0.505, 0.0, 0.05, np.radians(10)))
    assert same_grasp(a, top_down(0.5, 0.0, 0.05, np.pi))  # turned about the approach: same grasp
    assert not same_grasp(a, top_down(0.52, 0.0, 0.05))
    assert not same_grasp(a, top_down(0.5, 0.0, 0.05, np.radians(40)))


def test_choose_takes_the_best_score_and_the_first_of_a_tie() -> None:
    policy = ClearingPolicy()
    offers = [grasp(0.5, 0.5), grasp(0.6, 0.9), grasp(0.7, 0.9)]
    assert policy.choose(offers, itself) is offers[1]
    assert policy.choose([], itself) is None


def test_a_failed_grasp_is_never_offered_again_but_another_is() -> None:
    policy = ClearingPolicy()
    best, other = grasp(0.5, 0.9), grasp(0.6, 0.4)
    assert policy.record(False, best) is None  # one failure: go on
    assert policy.choose([best, other], itself) is other
    # the same grasp turned half a turn about its approach is still the failed one
    assert policy.choose([grasp(0.5, 0.95, yaw=np.pi)], itself) is None
    assert policy.failed_before(grasp(0.5, 0.1)) and not policy.failed_before(other)


def test_a_success_remembers_nothing_and_resets_the_failure_count() -> None:
    policy = ClearingPolicy(max_consecutive_failures=2)
    first = grasp(0.5, 0.9)
    assert policy.record(False, first) is None
    assert policy.record(True, grasp(0.6, 0.8)) is None
    assert policy.consecutive_failures == 0 and policy.successes == 1 and policy.attempts == 2
    assert policy.record(False) is None  # a failure without a grasp (nothing detected) counts too
    assert policy.record(False, grasp(0.7, 0.7)) == "repeated failures"
    assert len(policy.failed_poses) == 2  # the two failed grasps, not the success


def test_a_refused_grasp_is_never_offered_again_and_is_not_an_attempt() -> None:
    policy = ClearingPolicy(max_consecutive_failures=1)
    refused, other = grasp(0.5, 0.9), grasp(0.6, 0.4)
    for _ in range(3):  # refusals never end a run: nothing was tried
        policy.refuse(refused)
    assert policy.attempts == 0 and policy.consecutive_failures == 0 and policy.refusals == 3
    assert policy.stop_reason() is None
    assert policy.choose([refused, other], itself) is other


def test_runs_end_after_the_consecutive_failures_or_the_attempt_limit() -> None:
    policy = ClearingPolicy(max_consecutive_failures=3)
    assert [policy.record(False) for _ in range(3)] == [None, None, "repeated failures"]
    limited = ClearingPolicy(max_attempts=2)
    assert limited.record(True) is None and limited.record(True) == "attempt limit"
    assert limited.stop_reason() == "attempt limit"


def test_a_policy_that_could_never_run_is_refused() -> None:
    with pytest.raises(ValueError, match="max_consecutive_failures"):
        ClearingPolicy(max_consecutive_failures=0)
    with pytest.raises(ValueError, match="max_attempts"):
        ClearingPolicy(max_attempts=0)
