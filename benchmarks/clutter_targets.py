"""The clutter benchmark's targets: what each attempt plans on, and the queries that name one object.

- :func:`proposal_targets`: the pipeline's object proposals (geometry only, fixtures masked), each cut
  to the protocol's workspace volume: all that VGN / GIGA ever see.
- :func:`gt_targets`: the sim's ground-truth masks of the objects still on the table.
- :func:`query_options`: every query that names exactly one of the objects present, by ground truth
  with a margin (a query whose winner barely leads the runner-up would measure the margin, not the
  detector).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.cell import PickTarget
from core.frames import RGBDFrame
from perception import ProposalConfig, propose_objects
from pipeline import GraspTarget, PickPipeline
from sim import SimWorld
from sim.random_objects import random_object_info
from sim.scene import CLUTTER_CENTER_XY, CLUTTER_WORKSPACE_M, TABLE_HEIGHT

QueryKind = Literal["color", "category", "largest", "smallest", "leftmost", "rightmost", "nearest_tray", "topmost"]
QUERY_KINDS: tuple[QueryKind, ...] = get_args(QueryKind)

MIN_TARGET_PIXELS = 40
MIN_TARGET_POINTS = 20
WORKSPACE_TOP_M = 0.30
# Query margins: a query is asked only when its winner leads the runner-up by this much.
COLOR_MIN_MARGIN_DE = 8.0
SIZE_MIN_RATIO = 1.5
POSITION_MIN_MARGIN_M = 0.03
TOP_MIN_MARGIN_M = 0.02


def majority_object(frame: RGBDFrame, mask: npt.NDArray[np.bool_]) -> int | None:
    seg = frame.segmentation
    if seg is None or seg.shape != mask.shape:
        return None
    ids = seg[mask]
    ids = ids[ids >= 0]
    return int(np.bincount(ids).argmax()) if ids.size else None


def in_workspace(points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
    """Which points lie inside the protocol's workspace volume (the 30 cm square, from just below the
    table up to WORKSPACE_TOP_M above it): VGN / GIGA only ever see this volume (their TSDF is it)."""
    c = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    half = CLUTTER_WORKSPACE_M / 2.0
    return ((np.abs(c[:, 0] - CLUTTER_CENTER_XY[0]) <= half) & (np.abs(c[:, 1] - CLUTTER_CENTER_XY[1]) <= half)
            & (c[:, 2] >= TABLE_HEIGHT - 0.05) & (c[:, 2] <= TABLE_HEIGHT + WORKSPACE_TOP_M))


def proposal_targets(pipeline: PickPipeline, frame: RGBDFrame) -> list[GraspTarget]:
    """The frame's object proposals (geometry only, the cell's fixtures masked), each cut to the
    workspace volume (dropped when fewer than MIN_TARGET_POINTS points remain), as targets."""
    pset = propose_objects(frame, replace(ProposalConfig(), exclude_boxes=pipeline.cell.fixture_boxes()))
    out = []
    for prop in pset.proposals:
        keep = in_workspace(prop.points)
        if int(keep.sum()) < MIN_TARGET_POINTS:
            continue
        out.append(GraspTarget(
            object_points=prop.points[keep],
            scene_points=pset.scene_points[pset.scene_segment != prop.proposal_id],
            pick_target=PickTarget(frame=frame, mask=prop.mask, label=f"proposal {prop.proposal_id}", any_object=True),
            proposal_id=prop.proposal_id,
        ))
    return out


def gt_targets(pipeline: PickPipeline, frame: RGBDFrame, present: Sequence[int], seed: int,
               names: Sequence[str]) -> list[GraspTarget]:
    """The ground-truth mask of every object still on the table that the camera sees."""
    assert frame.segmentation is not None
    out = []
    for oid in present:
        mask = frame.segmentation == oid
        if int(mask.sum()) >= MIN_TARGET_PIXELS:
            target = pipeline.target_from_mask(frame, mask, seed=seed + oid, label=names[oid])
            out.append(replace(target, pick_target=replace(target.pick_target, any_object=True)))
    return out


def unique_best(values: dict[int, float], margin: float, *, ratio: bool = False) -> int | None:
    """The key of the largest value when it leads the runner-up by ``margin`` (``ratio``: is at least
    ``margin`` times it); a single key wins alone; None when the lead is too small."""
    if not values:
        return None
    order = sorted(values, key=lambda i: (-values[i], i))
    if len(order) == 1:
        return order[0]
    a, b = values[order[0]], values[order[1]]
    lead = a >= margin * b if ratio else a - b >= margin
    return order[0] if lead else None


@dataclass(frozen=True)
class NamedQuery:
    object_id: int
    kind: str
    text: str


def query_options(world: SimWorld, present: Sequence[int], frame: RGBDFrame,
                  kinds: Sequence[str]) -> list[NamedQuery]:
    """Every (object, query) where the query names exactly that object among those present, by ground
    truth with a margin (see the module constants), in a fixed order."""
    objs = [world.objects[i] for i in present]
    if not objs:
        return []
    aabbs = {o.object_id: world.object_aabb(o.object_id) for o in objs}
    centres = {i: (lo + hi) / 2.0 for i, (lo, hi) in aabbs.items()}
    cam = np.asarray(frame.cam_to_world, dtype=np.float64)
    tray = world.tray_center
    out: list[NamedQuery] = []

    def noun(i: int) -> str:
        e = world.objects[i].entry
        return "object" if e.random_id is not None else e.category

    def add(kind: str, text: str, values: dict[int, float], margin: float, ratio: bool = False) -> None:
        if kind in kinds:
            winner = unique_best(values, margin, ratio=ratio)
            if winner is not None:
                out.append(NamedQuery(winner, kind, text))

    if "color" in kinds:
        colors = Counter(o.entry.color for o in objs)
        for o in objs:
            e = o.entry
            if colors[e.color] != 1:
                continue
            if e.random_id is not None and random_object_info(e.random_id).color_margin < COLOR_MIN_MARGIN_DE:
                continue
            out.append(NamedQuery(o.object_id, "color", f"the {e.color} {noun(o.object_id)}"))
    if "category" in kinds:
        cats = Counter(o.entry.category for o in objs)
        for o in objs:
            if o.entry.random_id is None and cats[o.entry.category] == 1:
                out.append(NamedQuery(o.object_id, "category", f"the {o.entry.category}"))
    vol = {o.object_id: float(np.prod(o.entry.dims_m)) for o in objs}
    add("largest", "the biggest object", vol, SIZE_MIN_RATIO, ratio=True)
    add("smallest", "the smallest object", {i: 1.0 / max(v, 1e-12) for i, v in vol.items()}, SIZE_MIN_RATIO, ratio=True)
    lateral = {i: float((c - cam[:3, 3]) @ cam[:3, 0]) for i, c in centres.items()}
    add("leftmost", "the leftmost object", {i: -v for i, v in lateral.items()}, POSITION_MIN_MARGIN_M)
    add("rightmost", "the rightmost object", lateral, POSITION_MIN_MARGIN_M)
    to_tray = {i: -float(np.linalg.norm(c[:2] - tray[:2])) for i, c in centres.items()}
    add("nearest_tray", "the object nearest the tray", to_tray, POSITION_MIN_MARGIN_M)
    add("topmost", "the topmost object", {i: float(hi[2]) for i, (_, hi) in aabbs.items()}, TOP_MIN_MARGIN_M)
    return out
