"""The benchmark runner: in-process maps, the Ray fan-out (same results with 1 and N workers, loopback
only, no dashboard), and a clear message where Ray is missing."""

from __future__ import annotations

import os

import numpy as np
import pytest

from benchmarks import runner

_SETUP_CALLS: list[int] = []


def _square_noise(seed: int) -> list[float]:
    """A seeded result that depends on the item's seed only."""
    rng = np.random.default_rng(seed)
    return [float(v) for v in rng.normal(size=3) * seed]


def _count_setup() -> None:
    _SETUP_CALLS.append(os.getpid())


def _need_ray() -> None:
    """Skip where ray is not installed, except under CI (CI=true), which must have it."""
    if runner.ray_available():
        return
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"ray is not installed; CI must install it ({runner.RAY_PIN})")
    pytest.skip(f"ray is not installed here ({runner.RAY_PIN})")


def test_in_process_map_keeps_order_and_runs_setup_once() -> None:
    _SETUP_CALLS.clear()
    runner._SETUP_DONE.clear()
    seen: list[int] = []
    items = runner.seeded_items(10, 5)
    assert items == [10, 11, 12, 13, 14]
    results, info = runner.map_items(_square_noise, items, setup=_count_setup, on_result=lambda i, _: seen.append(i))
    assert results == [_square_noise(s) for s in items]
    assert seen == [0, 1, 2, 3, 4]
    assert info.backend == "in-process" and info.workers == 1
    assert len(_SETUP_CALLS) == 1 and _SETUP_CALLS[0] == os.getpid()
    runner.map_items(_square_noise, items, setup=_count_setup)
    assert len(_SETUP_CALLS) == 1  # once per process


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="workers"):
        runner.map_items(_square_noise, [1], workers=0)
    with pytest.raises(ValueError, match="count"):
        runner.seeded_items(0, -1)


def test_missing_ray_names_the_pin_and_the_in_process_way(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(runner, "ray_available", lambda: False)
    with pytest.raises(runner.RunnerError, match=r"ray==.*workers=1"):
        runner.map_items(_square_noise, [1, 2], workers=2)


@pytest.mark.slow  # starts a local Ray cluster (about 10 s here)
def test_ray_gives_the_in_process_results_on_loopback_without_dashboard() -> None:
    _need_ray()
    items = runner.seeded_items(3, 6)
    local, _ = runner.map_items(_square_noise, items)
    arrived: list[int] = []
    fanned, info = runner.map_items(_square_noise, items, workers=2, setup=_count_setup,
                                    on_result=lambda i, _: arrived.append(i))
    assert fanned == local
    assert sorted(arrived) == list(range(len(items)))
    assert info.backend == "ray" and info.ray_version
    assert info.node_addresses == (runner.LOOPBACK,)
    assert info.dashboard_url == ""
    import ray

    assert not ray.is_initialized()  # the cluster the runner started is shut down


def test_a_function_from_main_is_refused_for_ray() -> None:
    def local(seed: int) -> int:
        return seed

    local.__module__ = "__main__"
    with pytest.raises(runner.RunnerError, match="__main__"):
        runner.map_items(local, [1], workers=2)
    assert runner.map_items(local, [1, 2])[0] == [1, 2]  # in-process is fine
