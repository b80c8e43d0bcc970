"""The benchmark runner: in-process maps, the Ray fan-out (same results with 1 and N workers, loopback
only, no dashboard), and a clear message where Ray is missing."""

from __future__ import annotations

import os
from pathlib import Path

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


def _die_once(item: tuple[int, str]) -> list[float]:
    """Item (seed, folder): the first run of seed 4 kills its own process; every other run is seeded."""
    seed, folder = item
    marker = os.path.join(folder, f"died-{seed}")
    if seed == 4 and not os.path.exists(marker):
        open(marker, "w").close()
        os._exit(1)  # the worker process dies mid-item, as under the OOM killer
    return _square_noise(seed)


def _raise_and_count(item: tuple[int, str]) -> int:
    seed, folder = item
    with open(os.path.join(folder, "attempts"), "a") as f:
        f.write(f"{seed}\n")
    raise ValueError(f"item {seed} is bad")


@pytest.mark.slow  # starts a local Ray cluster twice (about 20 s here)
def test_an_item_whose_worker_dies_is_run_again_and_an_exception_is_not(tmp_path: Path) -> None:
    _need_ray()
    folder = str(tmp_path)
    items = [(seed, folder) for seed in runner.seeded_items(2, 5)]
    fanned, _ = runner.map_items(_die_once, items, workers=2)
    assert os.path.exists(os.path.join(folder, "died-4"))  # the worker did die once
    assert fanned == [_square_noise(seed) for seed, _ in items]
    with pytest.raises(ValueError, match="item 7 is bad"):
        runner.map_items(_raise_and_count, [(7, folder)], workers=2)
    with open(os.path.join(folder, "attempts")) as f:
        assert f.read().split() == ["7"]  # the function's own error is raised, not retried


def test_a_function_from_main_is_refused_for_ray() -> None:
    def local(seed: int) -> int:
        return seed

    local.__module__ = "__main__"
    with pytest.raises(runner.RunnerError, match="__main__"):
        runner.map_items(local, [1], workers=2)
    assert runner.map_items(local, [1, 2])[0] == [1, 2]  # in-process is fine
