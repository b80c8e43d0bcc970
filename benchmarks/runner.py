"""Fan seeded work items out over Ray, or run them in this process: one map for every benchmark.

    results, info = map_items(run_round, items, workers=4)            # a local Ray cluster, 4 at once
    results, info = map_items(run_round, items, workers=8, address="ray://head:10001")  # join one
    results, info = map_items(run_round, items)                       # workers=1: in this process, no Ray

``fn`` maps one item to one result; the results come back in the items' order, whatever order they
finished in. Determinism is the caller's part of the contract, and this module keeps to its own: every
item must carry everything its result depends on (its seed above all: ``seeded_items`` numbers them
``seed + i``), ``fn`` must be a module-level function (Ray pickles it by reference) and must not depend
on what an earlier item left in the process beyond caches that do not change results. Then a run gives
the same results with 1 worker and with N.

Ray (``ray`` from PyPI, an optional dependency; imported only when ``workers > 1`` or an address is
given):

- **local cluster** (no address): ``ray.init`` with ``num_cpus=workers``, no dashboard, usage stats off,
  a small object store, and every Ray process bound to loopback: the node address is 127.0.0.1
  (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read by Ray when it is imported, which makes Ray take the
  loopback address as the node's and its gRPC servers then listen on 127.0.0.1 only). The runner checks
  the node's address after start and refuses to run on anything else. The cluster is shut down when the
  map ends (one started by someone else is left running).
- **joining** (``address``, e.g. ``auto``, ``HOST:6379`` or ``ray://HOST:10001``): ``ray.init(address=...)``;
  ``workers`` then bounds how many items are in flight. The cluster's nodes must have this project
  installed at the same version (its modules are imported by reference, not shipped).

``setup`` (optional) runs once in each process before its first item (e.g. quieting a native library's
banner); ``on_result(index, result)`` is called in the driver as each result arrives (progress). An item
whose worker dies is run again (``WORKER_DEATH_RETRIES``), so one lost process does not lose a long run.

The embedded model's training-data rendering (``training/embedded/datagen.py``) fits the same map:
items ``(scene_seed, cfg)``, fn its ``render_item``, setup its ``silence_stdout`` (``generate_crops`` runs it so).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

T = TypeVar("T")
R = TypeVar("R")

RAY_PIN = "ray==2.61.0"
"""The Ray version this runner was written and tested against (``pip install ray==2.61.0``)."""
LOCAL_OBJECT_STORE_BYTES = 128 * 1024 * 1024
WORKER_DEATH_RETRIES = 2
"""How many times an item whose worker process died (killed, out of memory, a native crash) is run
again on another worker. Items are seeded and carry what their result depends on, so a rerun does the
lost run's work again (as far as the work itself repeats: the clutter rounds are not promised bit for
bit); an exception raised by ``fn`` itself is never retried."""
LOOPBACK = "127.0.0.1"
_LOOPBACK_ENV = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}


class RunnerError(RuntimeError):
    """The runner cannot run as asked (Ray missing, or a local cluster not on loopback)."""


@dataclass(frozen=True)
class RunnerInfo:
    """How a map ran: ``backend`` 'in-process' or 'ray'; for Ray its version, the address joined (None:
    a local cluster this runner started) and the node addresses seen."""

    backend: str
    workers: int
    address: str | None = None
    ray_version: str | None = None
    node_addresses: tuple[str, ...] = ()
    dashboard_url: str | None = None
    """The Ray dashboard's address ('' for none, as a local cluster of this runner has)."""

    def as_dict(self) -> dict[str, Any]:
        return {
            "backend": self.backend,
            "workers": self.workers,
            "address": self.address,
            "ray_version": self.ray_version,
            "node_addresses": list(self.node_addresses),
            "dashboard_url": self.dashboard_url,
        }


def ray_available() -> bool:
    """Whether ``ray`` can be imported here."""
    return importlib.util.find_spec("ray") is not None


def seeded_items(seed: int, count: int) -> list[int]:
    """The seeds of ``count`` work items: ``seed, seed + 1, ...`` (item i's result depends on seed + i only)."""
    if count < 0:
        raise ValueError("count must be >= 0")
    return [int(seed) + i for i in range(count)]


_SETUP_DONE: set[str] = set()


def _run_setup(setup: Callable[[], None] | None) -> None:
    if setup is None:
        return
    key = f"{setup.__module__}.{setup.__qualname__}"
    if key not in _SETUP_DONE:
        setup()
        _SETUP_DONE.add(key)


def _call(fn: Callable[[Any], Any], setup: Callable[[], None] | None, item: Any) -> Any:
    """What a Ray worker runs for one item (module level, so Ray pickles it by reference)."""
    _run_setup(setup)
    return fn(item)


def _import_ray(local: bool) -> Any:
    if not ray_available():
        raise RunnerError(
            f"ray is not installed: pip install {RAY_PIN} (or run with workers=1, in this process, without Ray)"
        )
    if local:
        for key, value in _LOOPBACK_ENV.items():
            os.environ.setdefault(key, value)
    import ray

    return ray


@contextlib.contextmanager
def ray_session(workers: int, address: str | None = None) -> Iterator[tuple[Any, RunnerInfo]]:
    """(the ray module, how it runs) for the block: a local loopback cluster of ``workers`` CPUs, or the
    cluster at ``address``. Shuts down only a cluster it started."""
    ray = _import_ray(local=address is None)
    started = False
    dashboard: str | None = None
    if not ray.is_initialized():
        if address is None:
            context = ray.init(
                num_cpus=workers,
                include_dashboard=False,
                object_store_memory=LOCAL_OBJECT_STORE_BYTES,
                log_to_driver=False,
                configure_logging=False,
            )
        else:
            context = ray.init(address=address, log_to_driver=False, configure_logging=False)
        dashboard = str(getattr(context, "dashboard_url", "") or "")
        started = True
    try:
        nodes = tuple(sorted({str(n.get("NodeManagerAddress", "")) for n in ray.nodes() if n.get("Alive", True)}))
        if address is None and started and nodes != (LOOPBACK,):
            raise RunnerError(
                f"the local Ray cluster runs on {nodes}, not on loopback only ({LOOPBACK}): ray was imported before "
                "the runner could set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0; set it in the environment"
            )
        yield ray, RunnerInfo("ray", workers, address, str(ray.__version__), nodes, dashboard)
    finally:
        if started:
            ray.shutdown()


def map_items(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    workers: int = 1,
    address: str | None = None,
    setup: Callable[[], None] | None = None,
    on_result: Callable[[int, R], None] | None = None,
    cpus_per_item: float = 1.0,
) -> tuple[list[R], RunnerInfo]:
    """``[fn(item) for item in items]`` in this process (``workers == 1`` and no address) or over Ray
    (see the module docstring), in the items' order; with the way it ran. An item's exception is raised
    here (the first one met, in order of completion)."""
    if workers < 1:
        raise ValueError("workers must be >= 1")
    if workers == 1 and address is None:
        _run_setup(setup)
        out: list[R] = []
        for i, item in enumerate(items):
            result = fn(item)
            out.append(result)
            if on_result is not None:
                on_result(i, result)
        return out, RunnerInfo("in-process", 1)
    if getattr(fn, "__module__", None) == "__main__":
        raise RunnerError(
            f"{getattr(fn, '__qualname__', fn)} is defined in __main__: Ray needs a function it can import by "
            "name (import it from its module, e.g. importlib.import_module('benchmarks.clutter').run_round)"
        )
    with ray_session(workers, address) as (ray, info):
        remote = ray.remote(num_cpus=cpus_per_item, max_retries=WORKER_DEATH_RETRIES, retry_exceptions=False)(_call)
        fn_ref = ray.put(fn)
        setup_ref = ray.put(setup)
        results: dict[int, R] = {}
        pending: dict[Any, int] = {}
        queue = list(enumerate(items))
        queue.reverse()
        while queue or pending:
            while queue and len(pending) < workers:
                i, item = queue.pop()
                pending[remote.remote(fn_ref, setup_ref, item)] = i
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                i = pending.pop(ref)
                results[i] = ray.get(ref)
                if on_result is not None:
                    on_result(i, results[i])
        return [results[i] for i in range(len(items))], info
