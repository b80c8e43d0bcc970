"""The benchmarks page: ``docs/benchmarks.md``, written from the committed results (``benchmarks/results/*.json``).

    python -m benchmarks.report            # (re)write docs/benchmarks.md
    python -m benchmarks.report --check    # write nothing; exit 1 when the page is not what this would write

The page is ``TEMPLATE`` (what each benchmark measures, how to read it) with each ``@name`` replaced by a block the
builders make from the JSON: tables, each followed by its files' ``"command"`` and recorded load. Every number comes
from a results file, formatted by fixed rules, from files read in sorted order: the same results give the same page.
A result without a ``"command"`` is an error; a JSON another result's command reads (``--phrasings FILE``) is an
input; a result no table shows goes under "Other results files". Reads JSON only (no torch, pybullet or viser).
"""

from __future__ import annotations

import argparse
import inspect
import itertools
import json
import re
import statistics
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
PAGE = ROOT / "docs" / "benchmarks.md"
REGENERATE = "python -m benchmarks.report"
Json = dict[str, Any]
Lines = list[str]
Blocks = dict[str, Lines]
Metric = tuple[str, str | int, tuple[str, ...]]  # row label, format (digits, "ms" or "counts"), dotted JSON paths


class ReportError(Exception):
    """The results cannot make a page: a file that is not JSON, a result without its command."""


@dataclass
class Results:
    """The results directory's JSON files by name; ``used`` collects the names the page has shown."""

    files: dict[str, Any]
    inputs: frozenset[str]
    used: set[str] = field(default_factory=set)

    def get(self, name: str) -> Json | None:
        if name in self.files:
            self.used.add(name)
        return self.files.get(name)

    def present(self, names: Iterable[str]) -> list[tuple[str, Json]]:
        return [(name, data) for name in names if (data := self.get(name)) is not None]


def load_results(directory: Path) -> Results:
    """Every ``*.json`` under ``directory``, by sorted name; a result without a ``"command"`` is an error."""
    files: dict[str, Any] = {}
    for path in sorted(directory.glob("*.json")):
        try:
            files[path.name] = json.loads(path.read_text())
        except ValueError as error:
            raise ReportError(f"{path.name}: not JSON ({error})") from error
    words = " ".join(str(d.get("command", "")) for d in files.values() if isinstance(d, dict)).split()
    inputs = frozenset(n for n in files for flag, word in itertools.pairwise(words)
                       if flag != "--json" and word.endswith("/" + n))
    bad = [n for n, d in files.items()
           if n not in inputs and not (isinstance(d, dict) and isinstance(d.get("command"), str))]
    if bad:
        raise ReportError(f'no "command" key in {", ".join(bad)} (under {directory}): '
                          "add the command that produced each to its JSON")
    return Results(files=files, inputs=inputs)


# ---------------------------------------------------------------- formatting


def num(x: Any, digits: int = 3) -> str:
    """A measured value: ``–`` when absent, yes / no, text as is, integers with separators, floats fixed."""
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, str):
        return x
    return f"{x:,}" if isinstance(x, int) else f"{x:,.{digits}f}"


def ms(x: Any) -> str:
    return "–" if x is None else f"{x:,.1f}" if x < 10 else f"{x:,.0f}"


def counts(d: dict[str, int] | None) -> str:
    """``{"a": 2, "b": 5}`` as ``b 5, a 2`` (most first, then by name); ``none`` when empty."""
    items = sorted((d or {}).items(), key=lambda kv: (-kv[1], kv[0]))
    return ", ".join(f"{k.replace('_', ' ')} {num(v)}" for k, v in items) or "none"


def value(d: Json, path: str, how: str | int) -> str:
    """The value at a dotted ``path`` of ``d``, formatted as ``how`` says (digits, ``ms`` or ``counts``)."""
    x: Any = d
    for key in path.split("."):
        x = x.get(key) if isinstance(x, dict) else None
    return ms(x) if how == "ms" else counts(x) if how == "counts" else num(x, int(how))


def named(r: Json) -> str:
    return {"heuristic": "seed heuristic", "cgn": "Contact-GraspNet"}.get(r["planner"]) or str(r["planner"])


def first(name: str, i: int) -> str:
    return f"`{name}`" if i == 0 else ""


def load(d: Json) -> str:
    """The load a run recorded: its load averages (1 / 5 / 15 min) or its 1-min load, and its CPU count."""
    machine = d.get("machine") or {}
    parts = [f"{label} {' / '.join(num(v, 2) for v in d[key])}" for label, key in (
        ("at start", "load_average_start"), ("at start", "load_start"), ("before", "load_average_before"),
        ("at end", "load_average_end"), ("at end", "load_end"), ("after", "load_average_after"),
        ("during", "load_average")) if isinstance(d.get(key), list)]
    text = "load average (1 / 5 / 15 min) " + ", ".join(parts) if parts else "load average not recorded"
    if (one := d.get("load_average_1min", machine.get("load_average_1min"))) is not None:
        text = f"1-min load average {num(one, 2)}"
    if cpus := d.get("cpu_count", machine.get("cpu_count")):
        text += f", {cpus} CPUs"
    return text + (f", torch threads {machine['torch_threads']}" if "torch_threads" in machine else "")


def table(head: Sequence[str], rows: Iterable[Sequence[str]]) -> Lines:
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    return [*out, *("| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows)]


def facts(res: Results, columns: Sequence[tuple[str, str]], metrics: Sequence[Metric]) -> Lines:
    """A table with one column per results file (``(header, name)``) and one row per metric."""
    runs = [(head, d) for head, name in columns if (d := res.get(name)) is not None]
    rows = [[label, *(" / ".join(value(d, p, how) for p in paths) for _, d in runs)] for label, how, paths in metrics]
    return table(["", *(head for head, _ in runs)], rows)


def sources(res: Results, names: Iterable[str]) -> Lines:
    """The commands behind a table, and the load each ran under."""
    out = ["", "Commands, and the load each ran under:", ""]
    for name, d in res.present(names):
        made = str(d.get("command_source", "")).startswith("reconstructed")
        note = " (reconstructed: see its `command_source`)" if made else ""
        out.append(f"- `{name}`: `{d['command']}`{note}; {load(d)}.")
    return out


# ---------------------------------------------------------------- detection, grounding, grasping, the CGN audit

DETECT = ("detect-embedded-both.json", "detect-embedded-8objects.json", "detect-embedded-60scenes.json",
          "detect-embedded-clahe.json", "detect-attributes-both.json", "detect-speed-vitb32.json",
          "detect-speed-vitb32-2threads.json")
WORDING = (*DETECT[:4], "detect-embedded-heldout-phrasings.json", "detect-embedded-heldout-phrasings-60scenes.json")
NOISE = ("detect-embedded-noise.json", "detect-embedded-noise-tray-fix.json")
OPERATORS = tuple(f"detect-embedded-operators-{kind}{when}.json" for kind in ("tune", "heldout", "heldout-objects")
                  for when in ("-before", ""))
TOP1 = "grounding top-1 (category / colour+category / spatial)"
PICK = ("pick-k1.json", "pick-k1-ours-only.json", "pick-k6.json", "pick-k6-ours-only.json",
        "pick-k6-40scenes-ours-heuristic.json")
CGN_PICKS = ("cgn-audit-pick-k1-10-before.json", "cgn-audit-pick-k1-10-after.json", "cgn-audit-pick-k1-40-after.json")


CAMERAS_PREFIX = "detect-embedded-cameras"
CAMERA_DEFAULT = tuple((f"detect-embedded-{n}.json", f"detect-embedded-{n}-cameras-code.json",
                        f"detect-embedded-{n}-cameras-trained.json")
                       for n in ("60scenes", "operators-tune", "operators-heldout", "operators-heldout-objects"))
"""Per default-camera file: on this code with the shipped model, and on the camera work's code with the
fixed-camera model and with the model trained over cameras."""


def camera_pose_text(r: Json) -> str:
    """A result's camera in a few words: resolution, vertical fov, eye, and the exposure when not 1."""
    c = r.get("camera_config") or {}
    if not c:
        return "–"
    eye = ", ".join(num(v, 2) for v in c["eye"])
    light = "" if c.get("exposure", 1.0) == 1.0 else f", exposure {num(c['exposure'], 2)}"
    tint = "" if list(c.get("tint", [1, 1, 1])) == [1, 1, 1] else ", tint " + "/".join(num(v, 2) for v in c["tint"])
    return f"{c['width']}x{c['height']}, fov {num(c['fov_deg'], 0)}, eye ({eye}){light}{tint}"


def cameras(res: Results) -> Blocks:
    """Per camera variant of every ``detect-embedded-cameras*.json``; and the default camera's files run
    again on the camera-independent code, beside the files they repeat."""
    rows = []
    names = sorted(n for n in res.files if n.startswith(CAMERAS_PREFIX))
    for name, d in res.present(names):
        for i, r in enumerate(d["results"]):
            rows.append([first(name, i), str(r.get("camera", "default")), camera_pose_text(r),
                         f"{r['scenes']} / {r['queries']}", top1(r),
                         f"{num(r['false_positive_rate'])} ({r['absent_queries']})",
                         f"{num(r.get('spatial_relation_accuracy'))} ({num(r.get('spatial_relation_cases'))})",
                         edge_text(r), num(r["mask_iou_median"])])
    again = []
    for before, after, trained in CAMERA_DEFAULT:
        for name, d in res.present((before, after, trained)):
            r = next(r for r in d["results"] if r["detector"] == "proposals")
            run = {before: "this code, shipped model", after: "the camera work's code, fixed-camera model",
                   trained: "the camera work's code, model trained over cameras"}[name]
            again.append([f"`{name}`", run,
                          f"{r['scenes']} / {r['queries']}", top1(r),
                          f"{num(r['false_positive_rate'])} ({r['absent_queries']})",
                          f"{num(r.get('spatial_relation_accuracy'))} ({num(r.get('spatial_relation_cases'))})"])
    return {"cameras": [*table(["file", "camera", "pose", "scenes / queries", TOP1, "false positives",
                                "spatial relations correct (cases)", "cut by the edge / in view / mostly out (queries)",
                                "mask IoU median"], rows), *sources(res, names)],
            "cameras_default": [*table(["file", "run", "scenes / queries", TOP1, "false positives",
                                        "spatial relations correct (cases)"], again),
                                *sources(res, [n for _, a, t in CAMERA_DEFAULT for n in (a, t)])]}


def edge_text(r: Json) -> str:
    """Grounding of the targets the image's edge cuts, of those wholly in view and of the objects mostly out
    of the image (no targets), with their counts; "–" for files from before each was measured."""
    edge = r.get("by_image_edge") or {}
    if not edge:
        return "–"
    cells = [edge.get(k) for k in ("cut", "in_view", "mostly_out")]
    return " / ".join(f"{num(c['grounding_top1'])} ({c['queries']})" if c else "–" for c in cells)


def top1(r: Json) -> str:
    if str(r["model"]).startswith("random:"):
        return "random weights: timing only"
    split = " / ".join(num(r["by_kind"].get(k, {}).get("grounding_top1")) for k in ("category", "color+category",
                                                                                   "spatial"))
    return f"{num(r['grounding_top1'])} ({split})"


def detection(res: Results) -> Blocks:
    rows, noise, wording, words = [], [], [], []
    for name, d in res.present(DETECT):
        for i, r in enumerate(d["results"]):
            ours = r["detector"] == "proposals"
            rows.append([first(name, i), r["model"], "ours" if ours else "sliding window",
                         f"{r['scenes']} / {r['queries']}", top1(r), num(r["box_hit_top1"]), num(r["mask_iou_median"]),
                         f"{num(r['false_positive_rate'])} ({r['absent_queries']})",
                         f"{ms(r['latency_ms_median'])} / {ms(r['latency_ms_p90'])}",
                         num(r["encoder_passes_per_frame"], 0),
                         "" if ours or "speedup" not in d else f"{num(d['speedup'], 1)}x"])
    for name, d in res.present(NOISE):
        ratios = d.get("latency_vs_noise_free", {})
        for i, r in enumerate(d["results"]):
            paired = ratios.get(f"{r['detector']}/{r['depth_noise']}", {}).get("latency_paired_ratio_median")
            noise.append([first(name, i), r["depth_noise"], top1(r), num(r["mask_iou_median"]),
                          f"{num(r['false_positive_rate'])} ({r['absent_queries']})", ms(r["latency_ms_median"]),
                          num(paired, 2)])
    for name, d in res.present(WORDING):
        r = next(r for r in d["results"] if r["detector"] == "proposals")
        pairs, touch = r.get("color_category_by_pair", {}), d.get("proposals_touching", {})
        wording.append([f"`{name}`", "held-out" if "--phrasings" in d["command"] else "vocabulary's own",
                        f"{r['scenes']} / {r['queries']}", top1(r),
                        *(f"{num(p['grounding_top1'])} ({p['queries']})" if (p := pairs.get(k)) else "–"
                          for k in ("trained", "validation", "held-out")),
                        f"{num(r.get('spatial_relation_accuracy'))} ({num(r.get('spatial_relation_cases'))})",
                        f"{num(touch.get('touching_mask_iou_median'))} / {num(touch.get('touching_mask_iou_min'))}"])
    operators = []
    for name, d in res.present(OPERATORS):
        r = next(r for r in d["results"] if r["detector"] == "proposals")
        phrasings = d["command"].split("--phrasings ", 1)[1].split(" ", 1)[0].rsplit("/", 1)[-1]
        operators.append([f"`{name}`", "before" if name.endswith("-before.json") else "after", f"`{phrasings}`",
                          f"{r['scenes']} / {r['queries']}", top1(r),
                          f"{num(r['false_positive_rate'])} ({r['absent_queries']})"])
    for name in sorted(res.inputs):
        words += [[first(name, i), k, "; ".join(f"“{p}”" for p in v)]
                  for i, (k, v) in enumerate(res.files[name].items())]
        res.used.add(name)
    return {"detect": [*table(["file", "model", "detector", "scenes / queries", TOP1, "box hit", "mask IoU median",
                               "false positives", "latency ms median / p90", "encoder passes / frame", "speedup"],
                              rows), *sources(res, DETECT)],
            "noise": [*table(["file", "depth noise", TOP1, "mask IoU median", "false positives", "latency ms median",
                              "latency vs none"], noise), *sources(res, NOISE)],
            "wording": [*table(["file", "wording", "scenes / queries", TOP1, "trained pairs", "validation pairs",
                                "held-out pairs", "spatial relations correct (cases)",
                                "touching masks IoU median / min"], wording), *sources(res, WORDING[4:])],
            "phrasings": table(["file", "category", "phrasings"], words),
            "operators": [*table(["file", "code", "phrasings", "scenes / queries", TOP1, "false positives"], operators),
                          *sources(res, OPERATORS)]}


def pick_table(res: Results, names: Sequence[str]) -> Lines:
    rows = []
    for name, d in res.present(names):
        span = f"{d['scenes']} ({d['seed']}-{d['seed'] + d['scenes'] - 1})"
        for i, r in enumerate(d["results"]):
            rows.append([first(name, i), str(d["objects"]), span, named(r), str(r.get("picks", "–")),
                         num(r.get("pick_success_rate")), num(r.get("grasp_success_rate")),
                         f"{ms(r.get('plan_ms_median'))} / {ms(r.get('plan_ms_p90'))}",
                         num(r.get("sim_seconds_per_pick"), 1), counts(r.get("failures_by_kind"))])
    return [*table(["file", "K", "scenes (seeds)", "planner", "picks", "pick success", "grasp success",
                    "plan ms median / p90", "sim s per pick", "failures by kind"], rows), *sources(res, names)]


def picking(res: Results) -> Blocks:
    runs = [(d, r) for _, d in res.present(("pick-k1.json", "pick-k6.json"))
            for r in d["results"] if "per_category" in r]
    per_cat = [[c, *(f"{num(p['pick_success_rate'])} ({p['picks']})" if (p := r["per_category"].get(c)) else "–"
                     for _, r in runs)] for c in sorted({c for _, r in runs for c in r["per_category"]})]
    plan_only = [[first(name, i), named(r), str(r["plans"]),
                  " / ".join(ms(r[f"plan_ms_{k}"]) for k in ("median", "p90", "min"))]
                 for name, d in res.present(("pick-plan-speed-k6.json",)) for i, r in enumerate(d["results"])]
    return {"pick": pick_table(res, PICK),
            "per_category": table(["category", *(f"K={d['objects']}, {named(r)}" for d, r in runs)], per_cat),
            "plan_only": [*table(["file", "planner", "plans", "plan ms median / p90 / min"], plan_only),
                          *sources(res, ("pick-plan-speed-k6.json",))],
            "cgn_picks": pick_table(res, CGN_PICKS)}


def cgn_audit(res: Results) -> Blocks:
    d = res.get("cgn-audit.json") or {"summary": {"whole_cloud": {}, "target": {}}}
    keys = ("reference.grasp_match.top10", "reference.grasp_match.top50", "ours.contact_hit.top10",
            "ours.contact_hit.top50", "ours.contact_hit.chance", "ours_same_as_reference")
    target = []
    for name, s in d["summary"]["target"].items():
        inp = d["integrations"][name]["input"]
        share = "" if inp["object_share"] is None else f", {num(inp['object_share'], 2)} of them on the target"
        crop = "no" if inp["crop"] == "none" else inp["crop"]
        target.append([name, d["integrations"][name]["ball_query"],
                       f"{crop} crop, at most {num(inp['max_points'])} points{share}",
                       *(" / ".join(num(s[f"{k}.top{n}"]) for n in (10, 50)) for k in ("contact_hit", "grasp_match")),
                       num(s["contact_hit.chance"]), num(s["on_target_predictions"], 1)])
    m, tol = d.get("match", {}), d.get("tol_m")
    return {"cgn_version": [f"`cgn-pytorch` {num(d.get('cgn_pytorch'))}, stand-ins: {num(d.get('stand_ins'))}"],
            "cgn_scenes": [num(len(d.get("scenes", {})))], "cgn_tol": [f"{ms(tol and tol * 1000)} mm"],
            "cgn_match": [f"origins within {ms(m.get('position_m', 0) * 1000)} mm, approach and closing axes within "
                          f"{num(m.get('angle_deg'), 0)} degrees of a labelled grasp"],
            "cgn_whole": [*table(["ball query", "reference grasp match top-10", "top-50", "ours contact hit top-10",
                                  "top-50", "chance", "ours = reference"],
                                 [[q, *(num(s[k]) for k in keys)] for q, s in d["summary"]["whole_cloud"].items()])],
            "cgn_target": [*table(["integration", "ball query", "input", "contact hit top-10 / top-50",
                                   "grasp match top-10 / top-50", "chance", "on-target predictions"], target),
                           *sources(res, ("cgn-audit.json",))]}


# ---------------------------------------------------------------- clutter removal

SETS = ("clutter-pile-random-dex-arm-5x100.json", "clutter-packed-random-dex-arm-5x100.json",
        "clutter-pile-random-dex-floating-5x100.json", "clutter-packed-random-dex-floating-5x100.json")
BASELINES = ("clutter-pile-random-dex-floating.json", "clutter-packed-random-dex-floating.json",
             "clutter-pile-random-dex-floating-cgn.json", "clutter-packed-random-dex-floating-cgn.json",
             "clutter-pile-random-dex-arm-cgn.json", "clutter-pile-random-dex-floating-cgn-100.json")
DEPTH = ("clutter-pile-random-none-floating.json", "clutter-pile-random-sensor-floating.json",
         "clutter-pile-random-dex-floating.json", "clutter-pile-random-dex-floating-no-depth-scale.json")
QUERY = "clutter-pile-random-dex-floating-query-100.json"
PLAN_TIME = (("clutter-pile-random-dex-arm-100-plan-time.json", "planner with the batched collision tests"),
             ("clutter-pile-random-dex-arm-100-plan-time-before.json", "the planner before them, from a worktree"),
             ("clutter-pile-random-dex-arm-100-plan-time-again.json", "the first planner again"),
             ("clutter-pile-random-dex-arm-100-tray-fix.json", "later code, another day"))
FOOTPRINT_MERGE = tuple((f"clutter-{scene}-random-dex-arm-100-footprint-merge-{when}.json", label)
                        for scene in ("pile", "packed")
                        for when, label in (("before", "before the footprint merge"), ("after", "with it"),
                                            ("in-height", "later code, reach on the table and in height apart")))
SLIVER = tuple((f"clutter-{scene}-random-dex-arm-100-{when}.json", label)
               for scene in ("pile", "packed")
               for when, label in (("footprint-merge-in-height", "a sliver joined from as near as any fragment"),
                                   ("sliver", "a sliver joins from a little farther")))
BAND_FLOOR = tuple((f"clutter-{scene}-random-dex-arm-100-band-floor-{when}.json", label)
                   for scene in ("pile", "packed")
                   for when, label in (("before", "the table on the plane could join an object"), ("after", "it stays table")))
GUARDED, UNSCALED = "before the arm's straight line in was a guarded move", "before the depth-scale measurement"
EARLIER = (("clutter-pile-random-dex-arm-100.json", GUARDED), ("clutter-packed-random-dex-arm-100.json", GUARDED),
           ("clutter-pile-random-none-arm.json", UNSCALED), ("clutter-packed-random-none-arm.json", UNSCALED),
           ("clutter-packed-random-none-floating.json", UNSCALED))
COLUMNS = (("scene", "scene"), ("hand", "hand"), ("noise", "noise"), ("rounds", "rounds (seeds)"),
           ("planner", "planner"), ("gsr", "GSR"), ("dr", "DR"), ("cleared", "rounds cleared"),
           ("plan", "plan ms median (p90)"), ("perceive", "perception ms median"), ("round", "round s mean"),
           ("scale", "depth scale"), ("failures", "failures by kind"), ("sets_gsr", "GSR mean ± std"),
           ("sets_dr", "DR mean ± std"))


def cell(d: Json, r: Json, key: str) -> str:
    """One clutter-table cell of planner result ``r`` in run ``d``."""
    c = d["config"]
    return {"scene": c["scenario"], "hand": c["hand"], "noise": c["depth_noise"],
            "rounds": f"{d['rounds']} ({d['seeds'][0]}-{d['seeds'][1]})", "planner": named(r), "gsr": num(r.get("gsr")),
            "dr": num(r.get("dr")), "cleared": f"{r.get('rounds_cleared')} of {r.get('rounds')}",
            "scale": {True: "measured and undone", False: "off"}.get(c.get("depth_scale"), "–"),
            "plan": f"{ms(r.get('plan_ms_median'))} ({ms(r.get('plan_ms_p90'))})",
            "perceive": ms(r.get("perceive_ms_median")), "round": num(r.get("round_wall_s_mean"), 1),
            "failures": counts(r.get("failures_by_kind")),
            **{f"sets_{k}": f"{num(s[f'{k}_mean'])} ± {num(s[f'{k}_std'])}" for k in ("gsr", "dr")
               if (s := r.get("seed_sets"))}}[key]


def clutter_table(res: Results, runs: Sequence[tuple[str, str]], keys: Sequence[str], only: str = "",
                  cite: bool = True) -> Lines:
    """One row per planner result of each ``(file, what differs)``; ``only`` keeps one planner's rows."""
    rows = [[first(name, i), *([what if i == 0 else ""] if what else []), *(cell(d, r, k) for k in keys)]
            for name, what in runs if (d := res.get(name)) is not None
            for i, r in enumerate(x for x in d["results"] if only in ("", x["planner"]))]
    head = ["file", *(["what differs"] if any(w for _, w in runs) else []), *(dict(COLUMNS)[k] for k in keys)]
    return [*table(head, rows), *(sources(res, [name for name, _ in runs]) if cite else [])]


def clutter(res: Results) -> Blocks:
    per_set, query, kinds = [], [], []
    for name, d in res.present(SETS):
        per_set += [[first(name, i), f"{p['seeds'][0]}-{p['seeds'][1]}", num(p["gsr"]), num(p["dr"])]
                    for i, p in enumerate(d["results"][0]["seed_sets"]["per_set"])]
    if (qd := res.get(QUERY)) is not None:
        r, q = qd["results"][0], qd["results"][0]["query"]
        query = [[f"`{QUERY}`", cell(qd, r, "rounds"), *(num(q[k]) for k in (
            "targets", "lifted_within_2", "lifted_first_try", "top_detection_is_named", "not_detected")),
                  num(r["gsr"]), num(r["dr"])]]
        kinds = [[k, num(v["targets"]), num(v["lifted_within_2"])] for k, v in sorted(q["by_kind"].items())]
    ref = res.files.get(SETS[0]) or {}
    return {"protocol": [f"- {line}" for line in ref.get("protocol_differences", [])], "protocol_file": [SETS[0]],
            "max_failures": [value(ref, "config.max_failures", 0)],
            "sets": clutter_table(res, [(n, "") for n in SETS], ("scene", "hand", "noise", "rounds", "sets_gsr",
                                  "sets_dr", "plan", "failures"), cite=False),
            "per_set": [*table(["file", "seeds", "GSR", "DR"], per_set), *sources(res, SETS)],
            "baselines": clutter_table(res, [(n, "") for n in BASELINES], ("scene", "hand", "noise", "rounds",
                                       "planner", "gsr", "dr", "cleared", "plan", "failures")),
            "depth": clutter_table(res, [(n, "") for n in DEPTH], ("noise", "scale", "rounds", "gsr", "dr", "plan",
                                   "perceive"), only="ours"),
            "query": table(["file", "rounds (seeds)", "targets", "lifted within two attempts", "lifted first try",
                            "top detection named", "not detected", "GSR", "DR"], query),
            "query_kinds": [*table(["kind", "targets", "lifted within two attempts"], kinds), *sources(res, (QUERY,))],
            "plan_time": clutter_table(res, PLAN_TIME, ("plan", "perceive", "round", "gsr", "dr")),
            "footprint_merge": clutter_table(res, FOOTPRINT_MERGE, ("scene", "rounds", "gsr", "dr", "cleared",
                                                                    "perceive", "failures")),
            "band_floor": clutter_table(res, BAND_FLOOR, ("scene", "rounds", "gsr", "dr", "cleared",
                                                          "perceive", "failures")),
            "sliver": clutter_table(res, SLIVER, ("scene", "rounds", "gsr", "dr", "cleared", "perceive", "failures")),
            "earlier": clutter_table(res, EARLIER, ("scene", "hand", "noise", "rounds", "planner", "gsr", "dr",
                                                    "plan"))}


# ---------------------------------------------------------------- ROS 2, the console view, soaks, fuzz, kill -9

ROS_RUNS = (("ros-detect.json", "current transport profile"),
            ("ros-detect-before-shm.json", "before the shared-memory profile"),
            ("ros-detect-rest.json", "earlier run, near rest"))
ROS_DETECT: tuple[Metric, ...] = (
    ("camera rate Hz / window s", 0, ("settings.rate_hz", "settings.seconds")),
    ("FPS sustained", 1, ("fps_sustained",)),
    ("stamp -> publish ms, median / p90", "ms", ("latency_ms_median", "latency_ms_p90")),
    ("stamp -> received here ms, median", "ms", ("receive_latency_ms_median",)),
    ("frames published / received / processed", 0, tuple(f"window.{k}" for k in (
        "camera_frames_published", "frames_received", "frames_processed"))),
    ("frames dropped by the node / lost in transport", 0, ("window.frames_dropped", "window.frames_not_received")),
    ("node's split ms: transport / wait / process", "ms",
     tuple(f"node_totals.{k}_ms_median" for k in ("transport", "wait", "process"))),
    ("camera stamps apart ms, p50 / p90", "ms", tuple(f"node_totals.stamp_interval_ms_{p}" for p in ("p50", "p90"))),
    ("arrivals apart ms, p10 / p90", "ms", tuple(f"node_totals.arrival_interval_ms_{p}" for p in ("p10", "p90"))),
    ("pipeline's own detect ms, median, no ROS", "ms", ("baseline_pipeline_detect_ms_median",)))
ROS_PICK: tuple[Metric, ...] = (
    ("console success / ROS action success", 3, ("console_success_rate", "ros_action_success_rate")),
    ("scenes with the same outcome / scenes", 0, ("same_outcome", "settings.scenes")))
VIEW_METRICS = (("Detect click -> grasps listed, median (s)", "detect_click_to_drawn_s_median", 3, 1),
                ("first Detect after start (s)", "first_detect_s", 3, 1),
                ("websocket KB per Detect, median", "bytes_per_detect_median", 0, 1000),
                ("camera images shown per second during a pick", "execute_camera_frames_per_s_median", 2, 1),
                ("3D frames drawn per second during a pick", "execute_frames_3d_per_s_median", 2, 1),
                ("arm poses sent per second during a pick", "execute_arm_poses_per_s_median", 2, 1),
                ("click answered during a pick, worst (ms)", "execute_click_to_painted_ms_max_median", 0, 1))
LIGHT = (("heavier frame", (1, 2, 3), "before-light-frame-"), ("light frame", (1, 2, 3, 4, 5), "light-frame-"),
         ("light frame, without the warm-up change", (1, 2, 3), "light-frame-4312dad-"))
VIEWS = (
    ("view_seed", (("seed console (baseline)", ("console-view-baseline.json",)),
                   ("operator view", ("console-view.json",)))),
    ("view_live", tuple((f"pair {p}, {mode}", (f"console-view-{pre}preview{suf}.json",))
                        for p, suf in ((1, ""), (2, "-2")) for mode, pre in (("full", "before-"), ("half", "")))),
    ("view_light", tuple((label, tuple(f"console-view-{pre}{i}.json" for i in runs)) for label, runs, pre in LIGHT)),
    ("view_dpr", tuple((f"pair {p}, {mode}", (f"console-view-{mode}-res-{p}.json",))
                       for p in (1, 2) for mode in ("full", "half"))))
SESSION = (("session-soak.json", ""), ("session-soak-viewpoint-before.json", "planned without a viewpoint"),
           ("session-soak-viewpoint-after.json", "the camera as the planner's viewpoint"),
           ("session-soak-viewpoint-200-before.json", "without a viewpoint"),
           ("session-soak-viewpoint-200-after.json", "the camera as viewpoint"))
TABS = ("soak-tabs.json", "soak-tabs-raw-80.json", "soak-tabs-raw-24.json")
CHECKS = ("rss_growth_under_150_mb", "no_thread_growth", "no_fd_growth", "all_episodes_recorded")
EPISODES: Metric = ("episodes executed / succeeded / in the recording", 0,
                    ("episodes_executed", "episodes_succeeded", "episodes_in_recording"))
SOAK: tuple[Metric, ...] = (
    EPISODES, ("pick success", 3, ("pick_success_rate",)),
    ("RSS MB after the first episode / last / max", 0, ("rss_mb_after_first", "rss_mb_last", "rss_mb_max")),
    ("RSS growth MB", 1, ("rss_growth_mb",)), ("RSS slope MB per episode", 2, ("rss_slope_mb_per_episode",)),
    ("episode s median / recording MB", 1, ("wall_s_median", "recording_mb")))
TAB_SOAK: tuple[Metric, ...] = (
    ("tabs connected / asked / kind", 0, ("tabs_connected", "tabs", "tab_kind")), EPISODES,
    ("growth measured from episode", 0, ("from_episode",)),
    ("RSS MB at that episode / last / max after it", 0, ("rss_mb_at_from", "rss_mb_last", "rss_mb_max_after_from")),
    ("RSS growth MB", 1, ("rss_growth_mb",)), ("RSS slope MB per episode", 2, ("rss_slope_mb_per_episode",)),
    ("threads then / last / max", 0, ("threads_at_from", "threads_last", "threads_max_after_from")),
    ("open fds then / last / max", 0, ("fds_at_from", "fds_last", "fds_max_after_from")),
    ("checks: " + " / ".join(k.replace("_", " ") for k in CHECKS), 0, tuple(f"checks.{k}" for k in CHECKS)),
    ("episode s median / recording MB", 1, ("wall_s_median_episode", "recording_mb")))
FUZZ: tuple[Metric, ...] = (
    ("GUI messages sent / not encodable", 0, ("messages_sent", "messages_not_encodable")),
    ("messages by type", "counts", ("messages_by_type",)), ("session calls", 0, ("session_calls",)),
    ("unhandled exceptions", 0, ("unhandled_exceptions",)),
    ("session refusals published / recorded", 0, ("refusals.session_published", "refusals.session_recorded")),
    ("access refusals counted / recorded", 0, ("refusals.access_counted", "refusals.access_recorded")),
    ("messages through the gate / picks during the fuzz", 0, ("gate_passed", "picks_during_fuzz")),
    ("pick afterwards: query / succeeded", 0, ("pick_after.query", "pick_after.success")),
    ("messages / s, calls / s", 1, ("messages_s", "calls_s")), ("events in the recording", 0, ("recorded_events",)))
KILL9: tuple[Metric, ...] = (
    ("rounds / killed at a random moment", 0, ("rounds", "rounds_killed")),
    ("killed rounds where every finished episode came back", 0, ("killed_rounds_all_recovered",)),
    ("killed mid-execute / mid-detect / between episodes / before the recording existed", 0, tuple(
        f"rounds_killed_{k}" for k in ("mid_execute", "mid_detect", "between_episodes",
                                       "before_the_recording_existed"))),
    ("episodes finished before the kills / recovered", 0, ("episodes_done_before_kills", "episodes_recovered")),
    ("recovered copies checked with `rerun rrd verify`", 0, ("verified_copies",)),
    ("episodes per run / full run s", 1, ("episodes_per_run", "full_run_s")))


def view_cell(res: Results, names: Sequence[str], key: str, digits: int, scale: float) -> str:
    values = [(v[0] if isinstance(v, list) else v) / scale
              for _, d in res.present(names) if (v := d.get(key)) is not None]
    text = ", ".join(num(v, digits) for v in values) or "–"
    return f"{text} ({num(statistics.median(values), digits)})" if len(values) > 2 else text


def the_rest(res: Results) -> Blocks:
    blocks: Blocks = {}
    for block, groups in VIEWS:
        rows = [[label, *(view_cell(res, n, key, digits, scale) for _, n in groups)]
                for label, key, digits, scale in VIEW_METRICS]
        blocks[block] = [*table(["", *(g for g, _ in groups)], [r for r in rows if set(r[1:]) != {"–"}]),
                         *sources(res, [n for _, g in groups for n in g])]
    heap = ["malloc heap in use MB after that episode, min / max"]
    for _, d in res.present(TABS):
        mb = [e["heap_in_use_mb"] for e in d["per_episode"]
              if e["episode"] >= d["from_episode"] and "heap_in_use_mb" in e]
        heap.append(f"{num(min(mb), 0)} / {num(max(mb), 0)}" if mb else "–")
    return {**blocks,
            "ros_detect": [*facts(res, [(f"`{n}`: {what}", n) for n, what in ROS_RUNS], ROS_DETECT),
                           *sources(res, [n for n, _ in ROS_RUNS])],
            "ros_pick": [*facts(res, [("`ros-pick.json`", "ros-pick.json")], ROS_PICK),
                         *sources(res, ("ros-pick.json",))],
            "session_soak": [*facts(res, [(f"`{n}`" + (f": {w}" if w else ""), n) for n, w in SESSION], SOAK),
                             *sources(res, [n for n, _ in SESSION])],
            "tab_soak": [*facts(res, [(f"`{n}`", n) for n in TABS], TAB_SOAK), "| " + " | ".join(heap) + " |",
                         *sources(res, TABS)],
            "fuzz": [*facts(res, [("`fuzz.json`", "fuzz.json")], FUZZ), *sources(res, ("fuzz.json",))],
            "kill9": [*facts(res, [("`kill9.json`", "kill9.json")], KILL9), *sources(res, ("kill9.json",))]}


# ---------------------------------------------------------------- the page

TEMPLATE = """
    # Benchmarks
    <!-- Generated by `python -m benchmarks.report` from benchmarks/results/*.json: do not edit by hand. -->

    The pick console's benchmarks run on seeded scenes, compare in the same run on the same scenes, and write JSON to
    `benchmarks/results/`. Each section says what its benchmark measures and how to read it; under each table are its
    files' commands and the load average while each ran (and the CPU count, where recorded).

    These machines are shared and noisy: wall times move with the load. Compare ratios and medians measured in the
    same run (one file, or files run back to back), not absolute times across files.

    `python -m benchmarks.report` regenerates this page from the JSON; `python -m benchmarks.report --check` fails
    when it is stale. Rates have three decimals, milliseconds are whole (one decimal under 10 ms); `–`: not measured.

    ## Detection
    `benchmarks.detect` renders seeded scenes and asks, per object, a query from its ground truth (its category, or
    its colour + category, whichever is unique in the scene), spatial queries with one unambiguous answer
    (superlatives, ordinals, left of / right of / next to a named object) and, per scene, one query naming an absent
    object. Every detector answers the same queries on the same frames. Ours (geometric proposals, one batched
    encoder pass per frame, a calibrated score, spatial words resolved in 3D) runs through the console's pick
    pipeline; the baseline is the seed's sliding-window CLIP.

    - **grounding top-1**: the share of queries whose top detection clears the threshold with a mask overlapping the
    target's by at least half their union (IoU). **box hit** (lenient): the top box contains the target's centroid.
    **mask IoU median**: per target, the best IoU of any proposal or window. **false positives**: the share of
    absent-object queries (how many in brackets) answered above the threshold.
    - **latency**: per frame, all its queries, rendering excluded; **speedup**: the window's median latency over
    ours, in the same run. `random:vit-b32` (random weights at ViT-B/32's size) only times the detectors. @detect

    ### Under depth noise
    Each scene is rendered once per kind of noise, one right after another, with the same queries; the pipeline
    undoes the depth scale it measures against the table. **latency vs none**: the median over scenes of each
    scene's latency over its noise-free one, measured back to back. The second file reruns the first command on later
    code. @noise

    ## Embedded-model grounding: training pairs and phrasings
    `color_category_by_pair` splits the colour + category queries by the embedded model's training: pairs it trained
    on, validation pairs, held-out pairs (top-1, queries in brackets). `--phrasings FILE` words the queries from a
    category -> phrasings JSON; the held-out file (below) holds synonyms the model never trained on. **Spatial
    relations**: the relation alone, with ground-truth naming. **Touching masks**: proposal masks on crafted scenes
    of touching objects. The first four files' commands are under Detection. @wording

    The phrasings files, the held-out synonyms' and the operators' below (`{color}` is the object's colour): @phrasings

    ### Operators' wordings: extra words around a known name
    Phrasings the way operators word them ("the shiny red mug", "my little cuppy", "the toothbrush cup"): a tuning
    file, a held-out file with other words, and a held-out file whose extra words are themselves everyday objects.
    **before**: the code before words around a name were read as the name (run from a copy of that code), **after**:
    the code now; same scenes and queries. @operators

    ## Detection across cameras
    `benchmarks.detect --camera NAMES` renders every scene once per camera variant (`sim.cameras`: named ones, and
    `random:N`, held-out random poses from low angles to straight down, 0.5-1.5 m, fov 40-75, 320-1280 px wide,
    exposure and tint) and reports each as its own result, same rules. A target is an object the camera shows: 20
    pixels, 0.5 cm^2 and at least half of its projection in the image (KITTI's bound on truncation); the queries
    for objects mostly out of the image are answered too and reported apart. Spatial words are the image's: left /
    right its columns, near / far its bottom / top edge on the table (`perception.spatial`), for the ground truth
    as for the detector. Every object with a pixel in the image stands in the relations, and one too small to be a
    target is never an answer or a reference: a relation it would answer is not asked. **cut by the edge / in view / mostly out**: grounding of the targets the image's edge cuts
    (their boxes measure only the part in view; a near camera cuts many), of those wholly in view, and of the
    queries for objects mostly out of the image (no targets; "–" where a file predates the measure).

    Files: no suffix is the shipped model on this code, trained with half its views from random cameras of the
    training split and calibrated on three views of each validation scene (`perception/weights/MODEL_CARD.md`);
    `-random-8-15` is the same on eight more held-out random cameras; `-hardest-60scenes` the three cameras lowest
    on spatial words there, over 60 scenes (the 20 that chose them among them). `-tune` is it on the tuning split's
    cameras and seeds (5000-5019), and `-tune-24-47` on 24 more tuning cameras, where a sliver's reach
    (`ProposalConfig.merge_sliver_distance`: a mug's handle seen past its body joins it) was chosen;
    `-no-sliver` files are the runs on the code before it (the tuning cameras 24-47 from a copy of that code).
    Before that, on `-tune`, the spatial words' weighing of each object by its fit
    (`perception.spatial.nth_target_probabilities`) was chosen; `-tune-unweighted-relations` and
    `-unweighted-relations` are the tuning and held-out runs on the code before it (held-out cameras 8-15
    were unchanged by it). `-targets-only-relations` are the two held-out runs on the code before that too,
    when objects too small to be targets did not stand in the relations. `-reach-in-3d` is that model on the code
    before a part over another's footprint was within reach on the table and in height (a duck seen from above
    parted at its hidden neck; `perception.proposals.merge`). `-slivers-as-targets` is it on the code before
    the half-in-view rule too, when every object of 20 pixels and 0.5 cm^2 was a target (its grounding equals
    the `-reach-in-3d` file's `grounding_top1_with_mostly_out`).
    `-flat-neighbourhood` is that model on the code before the clustering's neighbourhood followed the pixel step up
    an object's steep side (`ProposalConfig.sampled_slope_deg`). `-before` is the code and model before the camera
    work (spatial words by distance from the camera, a 40-pixel minimum object); `-fixed-camera-model` the model
    trained from the default camera and its jitter alone, on the code of its time; `-no-white-balance` that model
    on the code before the exposure and white balance read from the table (`perception.white_balance`; the same as
    `--no-white-balance` then), `-white-balance-only` the code with it but before a part over another's footprint
    joined it (`perception.proposals.merge`); `-trained` a first model trained with random cameras
    (`training.embedded.train --views 12 --random-views 4`, not shipped: worse on some cameras, its crops not
    white-balanced, calibrated on the default camera alone). @cameras

    The default camera's own files on this code, beside their runs on the code of the camera work (with the model
    trained from the default camera alone, then with a model trained over cameras):
    @cameras_default

    ## Grasping: pick K=1 and K=6
    `benchmarks.pick`: each graspable object of a seeded scene is the target in turn, through its ground-truth mask
    (so only grasping is tested); each planner's top valid grasp becomes a pick plan that pybullet executes, the scene
    rebuilt before every execution. K=1 covers every graspable catalog entry once; K>1 draws entries balanced over
    categories. **pick success**: lifted, carried and resting in the tray; **grasp success**: lifted and held after the
    lift. **plan ms**: the planner's wall time per object; it moves with what shares the cores (`*-ours-only` times
    ours alone on seeds where the three-planner files ran it beside Contact-GraspNet). No load is recorded. @pick

    Pick success by category (picks in brackets), the same runs: @per_category

    `--plan-only` times the planners alone: every target, several runs each, caches cleared, no physics. @plan_only

    ## Motion: planned, checked, timed
    `benchmarks.twin`: on seeded scenes, each object's best valid grasp goes through the pipeline's `plan_motion`
    (plan, time, twin check) as the console runs it; **valid refused** is the share the twin refused, **valid without
    a motion** the share no motion was found for. Bad motions are made by the benchmark, planned blind to part of
    the cell (so nothing avoided it), then checked by the pipeline's twin against the whole cell and the observed
    scene: **bad refused**. **whole pick ms**: planning, timing and checking a whole pick's motion, beside the grasp
    planner's time on the same targets. @motion_twin

    By kind of bad motion: @motion_twin_kinds

    The pick and clutter benchmarks on the same held-out seeds, before the motion stack (the sim's own IK loop) and
    after it (planned joint trajectories, checked in the twin, run by the sim's trajectory controller): @motion_pick

    @motion_clutter

    The grasp planner's time with the reachability check of each (pybullet's IK before, the motion stack's after),
    `--plan-only`, back to back: @motion_plan_speed

    ## Clutter removal
    `benchmarks.clutter` runs VGN / GIGA's clutter-removal protocol on our pipeline in pybullet: each round is a seeded
    scene of random held-out objects, heaped (`pile`) or stood apart (`packed`), with the protocol's `dex` depth
    noise (or `sensor`, `none`). Observe, grasp, remove, settle, until the table is clear, no grasp is proposed, or
    @{max_failures} failures in a row; a failed grasp is never repeated in its round.

    - **GSR** = successful grasps / executed attempts, **DR** = objects removed / objects placed, summed over rounds.
    - Targets are the pipeline's object proposals (no ground truth); the object the fingers close on is the one that
    counts. `floating` is the protocol's free hand; `arm` is our full Panda, which must place the object in the tray,
    its straight line in a guarded move. **plan ms**: per attempt, every target planned.
    - The full arm's rounds are not bit-repeatable: two runs of the same rounds differ by about a seed set's spread.

    How this protocol differs from the published one (`protocol_differences` in `@{protocol_file}`): @protocol

    ### Seed sets
    `--seed-sets K`: the protocol's K independent sets of rounds, each set's GSR / DR, their mean and deviation. @sets

    Each set: @per_set

    ### Against the baselines, on the same rounds
    Each file runs its planners on the same seeded scenes: compare the planners within a file. @baselines

    ### Depth noise and the depth scale
    Ours, pile, free hand, on the same rounds, by depth noise; `--no-depth-scale` leaves the depth scale as the camera
    gives it instead of measuring it against the table and undoing it. @depth

    ### Grounding in clutter (`--targets query`)
    A generated query names one object by colour, size or position; only that object lifted counts, with up to two
    attempts per target. **top detection named**: the share of attempts whose top detection was the named object.
    @query

    By kind of query: @query_kinds

    ### Plan time, back to back
    The same rounds with different planner code, in this order. Plan times compare only between runs made together;
    the perception time (which the planner does not touch) and the load show how fast the machine was. @plan_time

    ### Proposals: a part over another's footprint joins it
    A same-coloured part that stands over another's footprint now joins it whatever its size (a duck's head over
    its body). Packed and piled objects of one colour lie side by side, never sharing a footprint, so clutter should
    not change; each pair of rows was run together, the code before the change from a copy of it. The third row
    of each scene is a later run, on the code of every change since, the last of them such a part's reach
    measured on the table and in height apart (a camera above cannot see the neck a duck's head hides). @footprint_merge

    ### Proposals: the table round an object's base stays table
    The margin band gives an object back the bottom of its walls only where a pixel stands above the table (by a
    millimetre, or the table's measured noise where that is more): the table round a base, on the plane, no
    longer joins as a rim. Both rows use the model trained for any camera; each pair was run together, the code
    before the change from a copy of it. @band_floor

    ### Proposals: a sliver joins its object from a little farther
    A same-coloured cluster under a tenth of a bigger one's pixels joins it from 2.5 cm, not only from the 1.5 cm any
    fragment may be away (`ProposalConfig.merge_sliver_distance`): a mug's handle seen past its body, its roots
    hidden, is no object of its own. In clutter, objects of one colour touch and merged before; the first row of
    each scene is the run on the code before (the third footprint-merge row), the second this code. @sliver

    ### Earlier runs
    Superseded by the tables above, on other code; kept for reference. @earlier

    ## ROS 2: detect and pick
    `benchmarks.ros_detect` runs `pick-console ros-sim` and `ros-detect` as processes on a private loopback graph and
    measures a window after a warm-up: sustained FPS, the node's stamp -> publish latency (and to reception here),
    frames published, received, processed and dropped (the latest frame wins while the node is busy) or lost in
    transport, the node's latency split, and the pipeline's own detect time without ROS, measured just before.
    @ros_detect

    `benchmarks.ros_pick`: per seed, one ground-truth query picked twice on fresh copies of the scene, through the
    console session and through the ROS action; both outcomes come from physics. @ros_pick

    ## ROS 2 arm: the console driving an arm through its controllers
    `benchmarks.pick --cell both`: every target of each seeded scene picked twice, in process (the console's pipeline
    on the in-process sim, judged by physics) and through ROS 2 (a `pick-console ros-sim` per pick in its own process,
    the same pipeline here driving it through FollowJointTrajectory and GripperCommand, judged by physics in `ros-sim`
    and, separately, by the sensors). Same grasp planner, same masks, same frames. @ros_arm_pick

    `benchmarks.ros_stop`: Stop while the arm moves (the console's own client cancels the FollowJointTrajectory goal;
    `ros-sim` runs in step with the wall clock), then how soon every arm joint is at rest, in sim time as the controller
    measures it and in wall time as the joint states arrive here. @ros_stop

    `benchmarks.outcome`: the sensors' verdict (`pipeline.sensed`: the gripper's result, the fingers' width, a second
    look with the camera) against physics' on the same in-process picks; `--grasp-offset-m` moves each grasp sideways,
    so that the failure rules are exercised too. @outcome

    ## Calibration: the camera's pose
    `benchmarks.calibration accuracy`: the sim calibration `pick-console calibrate --sim` runs, once per seed, each
    seed with its own truth (the fixed camera's pose jittered by up to 5 cm per axis of eye and target, or the wrist
    mount moved by up to 3 mm and 1.5 degrees), the camera's depth noise on; the error of the chosen method's camera
    pose against the truth. The second file stresses the corners: pybullet's CPU renderer (its images sit half a
    pixel off their intrinsics) and Gaussian RGB noise. @calibration_accuracy

    `benchmarks.calibration picks`: each scene's object picked through the console's pipeline (the pick benchmark's
    trial: ground-truth mask, our planner, judged in physics) three times: with the default camera, with the camera
    moved and turned while its frames still carry the default pose, and with that moved camera's frames carrying
    the pose an eye-to-hand calibration of it measured (15 views, the same renderer as the picks), written to and
    read from a camera-pose file. @calibration_picks

    ## Console view: the operator's view in the browser
    `benchmarks.console_view` runs the console on the browser tests' crafted scene and headless Chromium opens it.

    - **Detect click -> grasps listed**: until the status line says the grasps are planned, median over the timed
    Detects (the first Detect after start-up apart); **websocket KB**: all frames the page received for a Detect.
    - During a pick: camera images shown and 3D frames drawn per second in the page, arm poses the server sent per
    second, and the page's slowest answer to a click (median over picks).
    - Chromium draws in software here, on the same cores as the sim and server, so every pose and frame costs a
    repaint. Day-to-day noise exceeds most code changes: compare the columns of one table, run back to back.

    ### The seed's console against the operator view @view_seed
    ### Live frames at full and at half resolution (`live_camera_scale`), back-to-back pairs @view_live
    ### A lighter 3D frame during a pick (decimated arm, thinned cloud, gizmo hidden); median in brackets @view_light
    ### The page at full and at half resolution (`?fixedDpr=0.5`), back-to-back pairs @view_dpr

    ## Session soak
    `benchmarks.session_soak`: a scripted operator through the headless `Session` (a fresh seeded scene every other
    episode, a ground-truth query, Detect, the best valid grasp, Execute; another object when one gives nothing to
    execute). RSS growth runs from after the first episode (one-off warm-up) to the last, with its least-squares
    slope; the recording is read back at the end. These JSONs record no load or CPU count. @session_soak

    ## Tab soak
    `benchmarks.soak_tabs`: the session soak's operator with tabs attached to the served console (headless Chromium,
    or raw websocket clients), all receiving every redraw, camera frame and arm pose. RSS, threads and open fds are
    read after every episode; malloc's heap in use (where recorded) tells live objects from memory malloc keeps.
    @tab_soak

    ## Fuzz: hostile input
    `benchmarks.fuzz`: the console served as `pick-console` serves it; two raw websocket clients through the auth
    proxy send random hostile GUI messages, then direct session calls get hostile arguments. Unhandled: a call raising
    anything but `SessionError`, a traceback on stderr, an "Internal error" in the GUI. Afterwards the session must
    complete a pick, and every refusal must be in the recording. @fuzz

    ## kill -9 recovery
    `benchmarks.kill9`: each round SIGKILLs a scripted, recording session at a random moment of its run. The file must
    read as incomplete and hold every episode the child finished; the copy `pick-console recover` writes must pass
    `rerun rrd verify` and hold the same episodes. @kill9

    ## Contact-GraspNet integration audit
    `benchmarks.cgn_audit` runs Contact-GraspNet (@{cgn_version}) on the package's own @{cgn_scenes} bundled scenes
    with labelled grasps: on the whole cloud through the package's own inference (`reference`) and our planner
    (`ours`), once per ball query (`before`: the nearest neighbours in the radius; `after`: the first by index, as the
    checkpoint's training did); on each target through our integration path, once per integration. **contact hit**:
    the share of predicted contacts within @{cgn_tol} of a labelled one among the top-10 / top-50 by confidence
    (chance: over all sampled points); **grasp match**: @{cgn_match}.

    Whole cloud: @cgn_whole

    On each target (means over the scenes): @cgn_target

    Contact-GraspNet in the pick benchmark (K=1), with the ball query before and after the audit's fix: @cgn_picks
    """


MOTION_PICK = ("motion-pick-k1-before.json", "motion-pick-k1-after.json", "motion-pick-k6-before.json",
               "motion-pick-k6-after.json")
MOTION_CLUTTER = (("motion-clutter-pile-before.json", "before"), ("motion-clutter-pile-after.json", "after"),
                  ("motion-clutter-packed-before.json", "before"), ("motion-clutter-packed-after.json", "after"))
TWIN = ("twin.json",)
MOTION_PLAN_SPEED = ("motion-plan-speed-before.json", "motion-plan-speed-after.json")


def motion(res: Results) -> Blocks:
    twin = [[f"`{name}`", f"{d['scenes']} x K={d['objects']} ({d['seed']}-{d['seed'] + d['scenes'] - 1})",
             f"{num(d['bad_refused_rate'])} ({d['bad_motions']})", f"{num(d['valid_refused_rate'])} ({d['valid_grasps']})",
             num(d["valid_no_motion_rate"]),
             f"{ms(d['whole_pick_plan_ms_median'])} ({ms(d['whole_pick_plan_ms_p90'])})", ms(d["grasp_plan_ms_median"])]
            for name, d in res.present(TWIN)]
    kinds = [[kind, str(v["made"]), num(v["refused_rate"])]
             for _, d in res.present(TWIN) for kind, v in d["bad_by_kind"].items()]
    plan_speed = [[first(name, i), named(r), str(r["plans"]),
                   " / ".join(ms(r[f"plan_ms_{k}"]) for k in ("median", "p90", "min"))]
                  for name, d in res.present(MOTION_PLAN_SPEED) for i, r in enumerate(d["results"])]
    clutter_rows = clutter_table(res, MOTION_CLUTTER, ("scene", "rounds", "gsr", "dr", "cleared", "plan", "round",
                                                      "failures"))
    return {"motion_twin": [*table(["file", "scenes (seeds)", "bad refused (motions)", "valid refused (grasps)",
                                    "valid without a motion", "whole pick ms median (p90)", "grasp plan ms median"],
                                   twin), *sources(res, TWIN)],
            "motion_twin_kinds": table(["bad motion", "made", "refused"], kinds),
            "motion_pick": pick_table(res, MOTION_PICK),
            "motion_plan_speed": [*table(["file", "planner", "plans", "plan ms median / p90 / min"], plan_speed),
                                  *sources(res, MOTION_PLAN_SPEED)],
            "motion_clutter": clutter_rows}


ROS_ARM_PICK = ("ros-arm-pick-k1.json", "ros-arm-pick-k6.json")
ROS_STOP = ("ros-stop.json",)
OUTCOME = ("outcome-k1.json", "outcome-k6.json", "outcome-k1-offset.json", "outcome-k6-offset.json")
ROS_STOP_METRICS: tuple[Metric, ...] = (
    ("stops measured / made", 0, ("measured", "stops")),
    ("cancel received -> at rest, sim ms, median / worst", "ms", ("sim_ms_median", "sim_ms_worst")),
    ("Stop -> a joint state at rest arrives here, wall ms, median / worst", "ms", ("wall_ms_median", "wall_ms_worst")),
    ("fastest joint at Stop, rad/s, median", 2, ("speed_at_stop_rad_s_median",)))


def ros_arm(res: Results) -> Blocks:
    picks = []
    for name, d in res.present(ROS_ARM_PICK):
        by_cell = {r.get("cell"): r for r in d["results"]}
        sim, ros = by_cell.get("sim") or {}, by_cell.get("ros") or {}
        picks.append([f"`{name}`", f"{d['scenes']} x K={d['objects']} ({d['seed']}-{d['seed'] + d['scenes'] - 1})",
                      f"{num(sim.get('pick_success_rate'))} ({num(sim.get('picks'))})",
                      f"{num(ros.get('pick_success_rate'))} ({num(ros.get('picks'))})",
                      num(len(ros.get("differs_from_sim") or [])), num(ros.get("sensed_vs_physics_agreement")),
                      counts(ros.get("failures_by_kind"))])
    outcome = [[f"`{name}`", f"{d['scenes']} x K={d['objects']}", num(d.get("grasp_offset_m"), 2), num(d["picks"]),
                num(d["physics_success_rate"]), num(d["sensed_success_rate"]), num(d["agreement"]),
                num(d["grasp_agreement"]), counts(d.get("sensed_failures_by_kind"))]
               for name, d in res.present(OUTCOME)]
    return {"ros_arm_pick": [*table(["file", "scenes (seeds)", "in process: success (picks)", "through ROS: success (picks)",
                                     "targets that differ", "sensors agree with physics", "ROS failures"], picks),
                             *sources(res, ROS_ARM_PICK)],
            "ros_stop": [*facts(res, [("`ros-stop.json`", "ros-stop.json")], ROS_STOP_METRICS), *sources(res, ROS_STOP)],
            "outcome": [*table(["file", "scenes", "grasp offset m", "picks", "physics success", "sensed success",
                                "agreement", "grasp agreement", "sensed failures"], outcome), *sources(res, OUTCOME)]}


CALIBRATION_ACCURACY = ("calibration-accuracy.json", "calibration-accuracy-tiny-noisy.json")
CALIBRATION_PICKS = ("calibration-picks.json",)


def calibration(res: Results) -> Blocks:
    accuracy = []
    for name, d in res.present(CALIBRATION_ACCURACY):
        for setup, r in d["setups"].items():
            accuracy.append([f"`{name}`", setup, f"{r['seeds'][0]}-{r['seeds'][1]}", d["renderer"],
                             num(d["rgb_noise_std"], 0), str(r["poses_used_max"]),
                             f"{num(r['translation_error_mm_median'], 2)} / {num(r['translation_error_mm_max'], 2)}",
                             f"{num(r['rotation_error_deg_median'], 3)} / {num(r['rotation_error_deg_max'], 3)}",
                             counts(r["methods_chosen"])])
    picks = []
    for name, d in res.present(CALIBRATION_PICKS):
        c = d["calibration"]
        picks.append([f"`{name}`", f"{len(d['scenes'])} x K={d['objects']} ({d['seed']}-{d['seed'] + len(d['scenes']) - 1})",
                      f"{num(d['perturbation']['translation_m'] * 100, 1)} cm, {num(d['perturbation']['rotation_deg'], 1)} deg",
                      *(f"{num(d[k]['pick_success'])} ({d[k]['picks']})" for k in ("unperturbed", "perturbed", "calibrated")),
                      num(d["calibrated_minus_unperturbed"]),
                      f"{num(c['translation_error_mm_median'], 2)} / {num(c['translation_error_mm_max'], 2)} mm, "
                      f"{num(c['rotation_error_deg_median'], 3)} / {num(c['rotation_error_deg_max'], 3)} deg",
                      counts(d["perturbed"]["failures_by_kind"])])
    return {"calibration_accuracy": [*table(["file", "setup", "seeds", "renderer", "RGB noise", "poses",
                                             "error mm median / max", "error deg median / max", "chosen"], accuracy),
                                     *sources(res, CALIBRATION_ACCURACY)],
            "calibration_picks": [*table(["file", "scenes (seeds)", "camera moved by", "unperturbed", "perturbed",
                                          "calibrated", "calibrated - unperturbed", "calibration error median / max",
                                          "perturbed failures"], picks), *sources(res, CALIBRATION_PICKS)]}


def render(res: Results) -> str:
    """The page, from the results: the same results always give the same text."""
    blocks = {k: v for build in (detection, cameras, picking, motion, cgn_audit, clutter, the_rest, ros_arm, calibration)
              for k, v in build(res).items()}
    rest = [n for n in res.files if n not in res.used and n not in res.inputs]
    blocks["others"] = ["## Other results files", "", "Not in a table yet:", *sources(res, rest)] if rest else []
    out: Lines = []
    items: Lines = []  # the paragraph or list being joined: a line starting "- " starts an item, others continue one
    for line in [*inspect.cleandoc(TEMPLATE).splitlines(), "", "@others"]:
        match = re.fullmatch(r"(.*?) ?(?:@(\w+))?", re.sub(r"@\{(\w+)\}", lambda m: blocks[m[1]][0], line))
        text, block = (match[1], match[2]) if match else (line, None)
        if text and not text.startswith("#") and items and not text.startswith("- "):
            items[-1] += " " + text
        elif text and not text.startswith("#"):
            items.append(text)
        if not text or block or text.startswith("#"):
            out += [*items, ""] if items else []
            items = []
        out += [text, ""] if text.startswith("#") else []
        out += [*blocks[block], ""] if block and blocks[block] else []
    return "\n".join(out).rstrip("\n") + "\n"


def first_difference(expected: str, actual: str) -> str:
    want, have = expected.splitlines(), actual.splitlines()
    for i, (a, b) in enumerate(zip(want, have, strict=False)):
        if a != b:
            c = next((k for k, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), min(len(a), len(b)))
            return (f"line {i + 1} differs at column {c + 1}: the page has {b[max(0, c - 30):c + 40]!r}, "
                    f"the results give {a[max(0, c - 30):c + 40]!r}")
    return f"line {min(len(want), len(have)) + 1}: the page {'ends early' if len(have) < len(want) else 'runs on'}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.report", description=(
        "Write docs/benchmarks.md from the committed benchmark results (benchmarks/results/*.json). With --check, "
        "write nothing and exit 1 when the page is not exactly what this would write."))
    parser.add_argument("--check", action="store_true",
                        help="write nothing; exit 1, naming the first differing line, when the page is stale")
    parser.add_argument("--results", type=Path, help=f"results directory (default {RESULTS.relative_to(ROOT)})")
    parser.add_argument("--page", type=Path, help=f"the page to write or check (default {PAGE.relative_to(ROOT)})")
    args = parser.parse_args(argv)
    page = args.page or PAGE
    again = REGENERATE + "".join(f" --{k} {v}" for k, v in (("results", args.results), ("page", args.page)) if v)
    try:
        text = render(load_results(args.results or RESULTS))
    except ReportError as error:
        print(f"benchmarks.report: {error}", file=sys.stderr)
        return 2
    if args.check:
        current = page.read_text() if page.exists() else None
        if current == text:
            return 0
        what = "does not exist" if current is None else "is stale: " + first_difference(text, current)
        print(f"{page} {what}; regenerate it with `{again}`", file=sys.stderr)
        return 1
    page.parent.mkdir(parents=True, exist_ok=True)
    page.write_text(text)
    print(f"wrote {page} ({len(text.splitlines())} lines)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
