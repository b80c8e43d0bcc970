"""The clutter benchmark's report: GSR and DR per planner, their spread over seed sets, and the
round logs in the shape the JSON keeps (timings apart, for comparing runs)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np


def _pct(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def summarize(rounds: list[dict[str, Any]], planner: str) -> dict[str, Any]:
    rs = [r for r in rounds if r["planner"] == planner]
    atts = [a for r in rs for a in r["attempts"]]
    executed = sum(r["executed"] for r in rs)
    successes = sum(r["successes"] for r in rs)
    objects = sum(r["objects"] for r in rs)
    plan_ms = [a["ms"]["plan"] for a in atts if "plan" in a["ms"]]
    perceive_ms = [a["ms"]["perceive"] for a in atts if "perceive" in a["ms"]]
    motion_ms = [a["ms"]["motion"] for a in atts if "motion" in a["ms"]]
    queries = [q for r in rs for q in r["queries"]]
    out: dict[str, Any] = {
        "planner": planner,
        "available": True,
        "rounds": len(rs),
        "objects": objects,
        "attempts": len(atts),
        "executed": executed,
        "successes": successes,
        "gsr": successes / executed if executed else None,
        "dr": successes / objects if objects else None,
        "rounds_cleared": sum(not r["left_on_table"] for r in rs),
        "removed_outside_workspace": sum(len(r["removed_outside_workspace"]) for r in rs),
        "end_reasons": dict(Counter(r["end"] for r in rs)),
        "failures_by_kind": dict(Counter(a["failure"] for a in atts if a["failure"])),
        "failures_by_phase": dict(Counter(a["phase"] or "unknown" for a in atts if not a["success"])),
        "plan_ms_median": _pct(plan_ms, 50),
        "plan_ms_p90": _pct(plan_ms, 90),
        "perceive_ms_median": _pct(perceive_ms, 50),
        "motion_ms_median": _pct(motion_ms, 50),
        "motion_refusals": sum(len(a.get("motion_refusals", [])) for a in atts),
        "round_wall_s_mean": float(np.mean([r["wall_s"] for r in rs])) if rs else None,
    }
    if queries:
        asked = [a for a in atts if a["query"] is not None]
        by_kind: dict[str, list[bool]] = {}
        for q in queries:
            by_kind.setdefault(q["kind"], []).append(q["lifted_within"] is not None)
        out["query"] = {
            "targets": len(queries),
            "lifted_within_2": sum(q["lifted_within"] is not None for q in queries) / len(queries),
            "lifted_first_try": sum(q["lifted_within"] == 1 for q in queries) / len(queries),
            "attempts": len(asked),
            "top_detection_is_named": (sum(a["target_object"] == a["named_object"] for a in asked) / len(asked)
                                       if asked else None),
            "not_detected": sum(a["failure"] == "not_detected" for a in asked),
            "by_kind": {k: {"targets": len(v), "lifted_within_2": sum(v) / len(v)} for k, v in sorted(by_kind.items())},
        }
    return out


TIMING_KEYS = frozenset({"ms", "wall_s", "plan_ms_median", "plan_ms_p90", "perceive_ms_median", "round_wall_s_mean"})


def strip_timings(value: Any) -> Any:
    """``value`` without its timing fields (:data:`TIMING_KEYS`): what must agree between runs."""
    if isinstance(value, dict):
        return {k: strip_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [strip_timings(v) for v in value]
    return value


def seed_set_spread(rounds: list[dict[str, Any]], planner: str, sets: Sequence[tuple[int, int]]) -> dict[str, Any]:
    """GSR and DR of each seed set (inclusive seed ranges) and their mean and standard deviation, as
    the protocol reports its independent runs."""
    per_set = []
    for lo, hi in sets:
        s = summarize([r for r in rounds if lo <= r["seed"] <= hi], planner)
        per_set.append({"seeds": [lo, hi], "rounds": s["rounds"], "gsr": s["gsr"], "dr": s["dr"]})
    out: dict[str, Any] = {"per_set": per_set}
    for key in ("gsr", "dr"):
        values = [float(v[key]) for v in per_set if v[key] is not None]
        out[f"{key}_mean"] = float(np.mean(values)) if values else None
        out[f"{key}_std"] = float(np.std(values)) if values else None
    return out


def compact_round_log(log: dict[str, Any]) -> dict[str, Any]:
    """A round's log with the attempts of successful picks reduced to their grasp (what a long run
    keeps, so its JSON stays small); failed attempts keep everything."""
    attempts = [a if not a["success"] else {"index": a["index"], "success": True, "grasp": a["grasp"]}
                for a in log["attempts"]]
    return {**log, "attempts": attempts}
