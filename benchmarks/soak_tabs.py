"""Soak benchmark with browsers attached: many episodes with 5 Chromium tabs watching; memory, threads and files stay flat.

    python -m benchmarks.soak_tabs --episodes 200 --tabs 5 --seed 0 --json benchmarks/results/soak-tabs.json

The console is served as ``pick-console`` serves it (auth proxy, access gate, GUI, token, loopback)
and ``--tabs`` headless Chromium tabs (Debian's /usr/bin/chromium through Playwright; never a
downloaded browser) open its URL and stay on it: the first holds control, the rest observe, and all
of them receive every redraw, live camera frame and arm pose. The episodes are the scripted operator
of ``benchmarks.session_soak`` (a fresh seeded scene every other episode, a query from the ground
truth, Detect, the best valid grasp, Execute), through the same session the tabs watch.

Reported after every episode: this process's resident memory (RSS, /proc), its thread count and its
open file descriptors; the tabs' connection count. The checks the issue sets: RSS growth from
episode ``--from-episode`` (default 10) to the last < 150 MB, no thread or fd growth over that span,
every executed episode in the recording. The JSON records the load average.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import sys
import time
import tracemalloc
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks._report import write_report
from benchmarks.browser import BACKGROUND_TAB_ARGS, CHROMIUM, launch_chromium
from benchmarks.session_soak import rss_mb, target_queries

TOKEN = "soak-token-" + "s" * 21


def open_fds() -> int:
    return len(os.listdir("/proc/self/fd"))


def threads() -> int:
    return len(os.listdir("/proc/self/task"))


def allocation_growth(base: tracemalloc.Snapshot, top: int) -> list[dict[str, Any]]:
    """The call sites whose live Python allocations grew most since ``base`` (tracemalloc must be on)."""
    now = tracemalloc.take_snapshot()
    stats = now.compare_to(base, "traceback")[:top]
    return [
        {"growth_kb": round(s.size_diff / 1024, 1), "count_growth": s.count_diff,
         "traceback": [f"{f.filename}:{f.lineno}" for f in s.traceback]}
        for s in stats
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.soak_tabs", description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--tabs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--objects", type=int, default=6)
    parser.add_argument("--from-episode", type=int, default=10, help="growth is measured from this episode (default 10)")
    parser.add_argument("--raw-tabs", action="store_true",
                        help="attach raw websocket clients that read everything at once instead of Chromium tabs "
                             "(tells the server's own memory from what slow browsers leave queued)")
    parser.add_argument("--record", type=Path, default=Path("runs/soak-tabs.rrd"))
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--trace-memory", type=int, default=0, metavar="N",
                        help="trace Python allocations from --from-episode on (tracemalloc: slower episodes) and "
                             "report the N call sites whose live allocations grew most by the last episode")
    args = parser.parse_args(argv)
    if args.episodes <= args.from_episode:
        parser.error("--episodes must be larger than --from-episode")
    if not args.raw_tabs and not CHROMIUM.exists():
        print("error: Debian chromium is not installed at /usr/bin/chromium", file=sys.stderr)
        return 2

    from playwright.sync_api import sync_playwright

    from console._memory import heap_in_use_mb, limit_malloc_arenas
    from console.serve import start_console
    from console.session import Session, SessionConfig, SessionError
    from recordings import read_episodes

    limit_malloc_arenas()
    trace_base: tracemalloc.Snapshot | None = None
    load_before = os.getloadavg()
    args.record.parent.mkdir(parents=True, exist_ok=True)
    session = Session(SessionConfig(seed=args.seed, num_objects=args.objects, record_path=args.record))
    console = start_console(session, host="127.0.0.1", port=0, token=TOKEN, verbose=False)
    rng = np.random.default_rng(args.seed)
    samples: list[dict[str, Any]] = []
    scene = 0
    executed: list[str] = []
    started = time.perf_counter()
    raw_clients: list[Any] = []
    growth: list[dict[str, Any]] = []
    try:
        with contextlib.ExitStack() as stack:
            browser = None
            if args.raw_tabs:
                from benchmarks.viser_client import RawClient

                for _ in range(args.tabs):
                    raw_clients.append(RawClient(f"ws://127.0.0.1:{console.port}/?token={TOKEN}"))
            else:
                playwright = stack.enter_context(sync_playwright())
                browser = launch_chromium(playwright, BACKGROUND_TAB_ARGS)
                context = browser.new_context(viewport={"width": 1280, "height": 800})
                for _ in range(args.tabs):
                    page = context.new_page()
                    page.goto(console.url)
                    page.get_by_role("button", name="Detect").wait_for(timeout=120_000)
            deadline = time.monotonic() + 60
            while len(console.gate.control.clients) < args.tabs and time.monotonic() < deadline:
                time.sleep(0.2)
            tabs_connected = len(console.gate.control.clients)
            for episode in range(args.episodes):
                episode_started = time.perf_counter()
                if episode % 2 == 0 and episode > 0:
                    scene += 1
                    session.new_scene(args.seed + scene)
                queries = target_queries(session, rng)
                if not queries:
                    scene += 1
                    session.new_scene(args.seed + scene)
                    queries = target_queries(session, rng)
                outcome = None
                for query in queries:
                    try:
                        session.detect(query)
                        valid = [i for i, g in enumerate(session.snapshot().grasps) if g.valid]
                        if not valid:
                            continue
                        session.select_grasp(valid[0])
                        outcome = session.execute()
                        executed.append(query)
                        break
                    except SessionError:
                        continue
                gc.collect()
                sample = {
                    "episode": episode,
                    "executed": outcome is not None,
                    "success": bool(outcome.success) if outcome is not None else False,
                    "rss_mb": round(rss_mb(), 1),
                    "heap_in_use_mb": round(heap_in_use_mb() or float("nan"), 1),
                    "threads": threads(),
                    "fds": open_fds(),
                    "tabs": len(console.gate.control.clients),
                    "broadcast_messages": len(console.server._websock_server._broadcast_buffer.message_from_id),
                    "wall_s": round(time.perf_counter() - episode_started, 2),
                }
                for client in raw_clients:  # they keep what they read: drop it, as a browser does
                    client.messages.clear()
                    client.types.clear()
                samples.append(sample)
                if args.trace_memory and episode == args.from_episode:
                    # Started here, not at launch: tracing the imports and model loading costs minutes,
                    # and only what is allocated from now on and still alive at the end is growth.
                    tracemalloc.start(8)
                    trace_base = tracemalloc.take_snapshot()
                if tracemalloc.is_tracing():
                    sample["traced_mb"] = round(tracemalloc.get_traced_memory()[0] / 2**20, 1)
                print(f"soak: {sample}", file=sys.stderr, flush=True)
            if trace_base is not None:  # before anything is closed, so what the session holds still counts
                growth = allocation_growth(trace_base, args.trace_memory)
            if browser is not None:
                browser.close()
            for client in raw_clients:
                client.close()
    finally:
        console.close()
        session.close()
    recorded = read_episodes(args.record)
    base = samples[args.from_episode]
    last = samples[-1]
    span = samples[args.from_episode :]
    rss = np.array([s["rss_mb"] for s in span])
    report = {
        "benchmark": "soak_tabs",
        "episodes": args.episodes,
        "tabs": args.tabs,
        "tab_kind": "raw websocket clients" if args.raw_tabs else "headless Chromium",
        "tabs_connected": tabs_connected,
        "episodes_executed": len(executed),
        "episodes_succeeded": sum(s["success"] for s in samples),
        "episodes_in_recording": len(recorded),
        "all_executed_in_recording": [e.query for e in recorded] == executed,
        "from_episode": args.from_episode,
        "rss_mb_at_from": base["rss_mb"],
        "rss_mb_last": last["rss_mb"],
        "rss_mb_max_after_from": float(rss.max()),
        "rss_growth_mb": round(last["rss_mb"] - base["rss_mb"], 1),
        "rss_slope_mb_per_episode": round(float(np.polyfit(np.arange(len(rss)), rss, 1)[0]), 3) if len(rss) > 1 else 0.0,
        "threads_at_from": base["threads"],
        "threads_last": last["threads"],
        "threads_max_after_from": max(s["threads"] for s in span),
        "fds_at_from": base["fds"],
        "fds_last": last["fds"],
        "fds_max_after_from": max(s["fds"] for s in span),
        "checks": {
            "rss_growth_under_150_mb": last["rss_mb"] - base["rss_mb"] < 150,
            "no_thread_growth": last["threads"] <= base["threads"],
            "no_fd_growth": last["fds"] <= base["fds"],
            "all_episodes_recorded": len(recorded) == len(executed),
        },
        "wall_s": round(time.perf_counter() - started, 1),
        "wall_s_median_episode": round(float(np.median([s["wall_s"] for s in samples])), 2),
        "recording": str(args.record),
        "recording_mb": round(args.record.stat().st_size / 2**20, 1),
        "load_average_before": [round(v, 2) for v in load_before],
        "load_average_after": [round(v, 2) for v in os.getloadavg()],
        "per_episode": samples,
    }
    if growth:
        report["allocation_growth"] = growth
    write_report(report, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
