"""Spatial relations resolved in 3D from the proposals' geometry (the model never sees these words).

The words mean what the operator sees in the camera image, whatever the camera's pose: left / right are
the image's columns, near / far its bottom and top edges (the near side and the far side of the table as
the image shows it). Each is computed from the 3D box centre and the camera pose, not from the mask's
pixels (a mask may be clipped or merged), so that a tall object's top does not count as farther than its
footprint, and with any camera: straight down, from the side, low, rolled.

Conventions (world frame, metres; the camera pose comes with the frame):

- lateral position (:func:`lateral_at`): the image column of the object's 3D box centre, as the tangent
  of its bearing right of the optical axis (x / z in the OpenCV camera frame, (u - cx) / fx): larger is
  further right in the image ("leftmost", "rightmost", "left of", "right of"). The column, not the offset
  along the camera's x axis: from a low camera a far object a little left of the middle is further left
  in 3D than a near one at the image's left edge, but the operator sees the near one leftmost;
- depth on the table (:func:`depth_at`): the box centre's horizontal position along the table direction
  that runs up the image, :func:`far_direction`: the horizontal part of the camera's forward axis plus
  its image-up axis (z - y of the OpenCV frame). Larger is nearer the image's top edge, the far side:
  "farthest", "behind X"; smaller is nearer its bottom edge: "nearest" ("closest (to the camera)", "from
  the front"), "in front of X". For a camera looking obliquely down (the default), that direction is
  where the camera looks, so this is the depth of the object's footprint from the camera: a line across
  the table at one depth is one image row for an unrolled camera. For a camera looking straight down it
  is the image's up direction, where distance from the camera would only rank heights. Only a camera whose
  forward and image-up axes cancel horizontally (looking up, upside down) has no such direction; there the
  Euclidean distance from the camera centre stands in;
- size: the volume of the oriented 3D box;
- height: the object's highest point ("topmost": the one on top of a pile; "bottommost": the lowest top);
- "next to X": the smallest horizontal (xy) distance between box centres, X itself excluded;
- "in the tray": the box centre's xy inside a named world-frame region (``regions["tray"]`` as
  (lo, hi) corners); without a known region the relation is reported unresolved and not applied;
- a binary relation whose reference names a known region ("the one nearest the tray", "left of the
  bin") takes the region's box as its reference object (the tray is a fixture, never a proposal).

Resolution order: region and binary filters first (left of / right of / behind / in front of X keep
the candidates on that side of X), then the superlatives rank what is left (the first superlative is
the primary key, later ones break ties) and the relation's ``rank`` picks the n-th ("the second mug
from the left"). With a binary relation and no superlative the candidates are ordered by closeness to
the reference. Given each candidate's probability of fitting the query (``fits``), the winner is the one
most probably the n-th that fits rather than the n-th in the ranking (:func:`nth_target_probabilities`).
A relation no candidate satisfies fails: the result says why and names no object.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.detection import BINARY_RELATIONS, ObjectProposal, Relation
from core.vocabulary import SUPERLATIVES, SuperlativeKind, is_superlative, region_named

Region = tuple[tuple[float, float, float], tuple[float, float, float]]
FAR_DIRECTION_MIN = 1e-6
"""Below this length the horizontal part of (forward - down) gives no far direction (see the module)."""
MIN_DEPTH_M = 1e-3
"""The smallest camera-frame depth :func:`lateral_at` divides by."""


def lateral_at(center: npt.ArrayLike, cam_to_world: npt.NDArray[np.float64]) -> float:
    """A world point's image column as the tangent of its bearing (x / z in the camera frame; larger =
    further right in the image). Points at or behind the camera plane count as at ``MIN_DEPTH_M``."""
    cam = np.asarray(cam_to_world, dtype=np.float64)
    rel = np.asarray(center, dtype=np.float64) - cam[:3, 3]
    return float(rel @ cam[:3, 0]) / max(float(rel @ cam[:3, 2]), MIN_DEPTH_M)


def far_direction(cam_to_world: npt.NDArray[np.float64]) -> npt.NDArray[np.float64] | None:
    """The unit horizontal direction on the table that runs up the image (see the module), or None for a
    camera that has none."""
    cam = np.asarray(cam_to_world, dtype=np.float64)
    away = cam[:3, 2] - cam[:3, 1]
    away[2] = 0.0
    norm = float(np.linalg.norm(away))
    return away / norm if norm > FAR_DIRECTION_MIN else None


def depth_at(center: npt.ArrayLike, cam_to_world: npt.NDArray[np.float64]) -> float:
    """A world point's depth on the table as the image shows it (larger = nearer the image's top edge,
    the far side; see the module), from the camera's foot point; the distance from the camera where the
    camera has no far direction."""
    cam = np.asarray(cam_to_world, dtype=np.float64)
    rel = np.asarray(center, dtype=np.float64) - cam[:3, 3]
    far = far_direction(cam)
    return float(np.linalg.norm(rel)) if far is None else float(rel @ far)


def lateral(p: ObjectProposal, cam_to_world: npt.NDArray[np.float64]) -> float:
    """A proposal's :func:`lateral_at` (its box centre)."""
    return lateral_at(p.center, cam_to_world)


def depth(p: ObjectProposal, cam_to_world: npt.NDArray[np.float64]) -> float:
    """A proposal's :func:`depth_at` (its box centre)."""
    return depth_at(p.center, cam_to_world)


def volume(p: ObjectProposal) -> float:
    return float(np.prod(np.asarray(p.extents, dtype=np.float64)))


def superlative_key(kind: SuperlativeKind, p: ObjectProposal, cam_to_world: npt.NDArray[np.float64]) -> float:
    """Sort key of a superlative (smaller = better)."""
    if kind == "leftmost":
        return lateral(p, cam_to_world)
    if kind == "rightmost":
        return -lateral(p, cam_to_world)
    if kind == "nearest":
        return depth(p, cam_to_world)
    if kind == "farthest":
        return -depth(p, cam_to_world)
    if kind == "largest":
        return -volume(p)
    if kind == "smallest":
        return volume(p)
    if kind == "topmost":
        return -p.top_z
    if kind == "bottommost":
        return p.top_z
    raise ValueError(f"not a superlative: {kind!r}")


def _same(a: ObjectProposal, b: ObjectProposal) -> bool:
    if a is b:
        return True
    if a.mask.shape == b.mask.shape:
        inter = np.logical_and(a.mask, b.mask).sum()
        union = np.logical_or(a.mask, b.mask).sum()
        return bool(union and inter / union > 0.5)
    return bool(np.allclose(a.center, b.center))


def region_proposal(region: Region) -> ObjectProposal:
    """A stand-in proposal for a named region's box (lo, hi): its centre and extents, no pixels or
    points; what a binary relation measures against when its reference is the region."""
    lo, hi = np.asarray(region[0], dtype=np.float64), np.asarray(region[1], dtype=np.float64)
    return ObjectProposal(
        proposal_id=-1,
        mask=np.zeros((0, 0), dtype=bool),
        box_xyxy=(0, 0, 0, 0),
        points=np.zeros((0, 3), dtype=np.float64),
        colors=np.zeros((0, 3), dtype=np.uint8),
        center=(lo + hi) / 2.0,
        extents=np.abs(hi - lo),
        rotation=np.eye(3),
    )


def _xy_gap(a: ObjectProposal, b: ObjectProposal) -> float:
    return float(np.linalg.norm(np.asarray(a.center)[:2] - np.asarray(b.center)[:2]))


@dataclass
class Resolution:
    """order: indices into the candidates, best first, of those satisfying every applied relation
    (empty when ``failed``). notes: one line per relation saying how it was resolved."""

    order: list[int]
    notes: list[str] = field(default_factory=list)
    failed: bool = False


def nth_target_probabilities(fits: npt.ArrayLike, rank: int) -> npt.NDArray[np.float64]:
    """For candidates in a relation's order (``fits``: each one's probability of being what the query names),
    the probability that each is the ``rank``-th of them that is: its own fit times the chance that exactly
    ``rank - 1`` of those before it are (a Poisson-binomial over the prefix)."""
    p = np.clip(np.asarray(fits, dtype=np.float64), 0.0, 1.0)
    before = np.zeros(rank)  # before[k]: P(exactly k of the candidates so far fit), k < rank
    before[0] = 1.0
    out = np.zeros(len(p))
    for i, fit in enumerate(p):
        out[i] = fit * before[rank - 1]
        shifted = np.concatenate([[0.0], before[:-1]])
        before = before * (1.0 - fit) + shifted * fit
    return out


def resolve(
    candidates: list[ObjectProposal],
    relations: list[Relation],
    cam_to_world: npt.NDArray[np.float64],
    reference: Callable[[str], ObjectProposal | None] | None = None,
    regions: dict[str, Region] | None = None,
    fits: npt.ArrayLike | None = None,
) -> Resolution:
    """Apply ``relations`` to ``candidates`` (already in the order to keep on ties, e.g. by score).

    ``fits``: each candidate's calibrated probability of being what the query names (a calibrated
    encoder's score), or None when the candidates are taken as certain. With them, the winner of a ranking
    is the candidate most probably the one asked for (:func:`nth_target_probabilities`), not the first in
    the ranking: a purple cup that scores 0.1 for "blue" must not be "the leftmost blue object" because it
    stands left of a blue one that scores 0.9."""
    idx = list(range(len(candidates)))
    fit = None if fits is None else np.asarray(fits, dtype=np.float64)
    notes: list[str] = []
    if not relations:
        return Resolution(idx)
    cam = np.asarray(cam_to_world, dtype=np.float64)
    refs: list[ObjectProposal] = []
    for rel in relations:
        if rel.kind == "in":
            region = (regions or {}).get(rel.region or "")
            if region is None:
                notes.append(f"in: {rel.region} unresolved (no '{rel.region}' region known to the detector)")
                continue
            lo, hi = np.asarray(region[0], float), np.asarray(region[1], float)
            idx = [i for i in idx if np.all(candidates[i].center[:2] >= lo[:2]) and np.all(candidates[i].center[:2] <= hi[:2])]
            notes.append(f"in: {rel.region} -> {len(idx)} candidate(s) inside")
            if not idx:
                return Resolution([], notes, failed=True)
        elif rel.kind in BINARY_RELATIONS:
            region_name = region_named(rel.reference)
            if region_name is not None:  # a region word never names an object
                if region_name not in (regions or {}):
                    notes.append(f"{rel.describe()}: no '{region_name}' region known to the detector")
                    return Resolution([], notes, failed=True)
                ref = region_proposal((regions or {})[region_name])
            else:
                ref = reference(rel.reference or "object") if reference is not None else None
            if ref is None:
                notes.append(f"{rel.describe()}: reference '{rel.reference}' not found")
                return Resolution([], notes, failed=True)
            refs.append(ref)
            idx = [i for i in idx if not _same(candidates[i], ref)]
            if rel.kind == "left_of":
                idx = [i for i in idx if lateral(candidates[i], cam) < lateral(ref, cam)]
            elif rel.kind == "right_of":
                idx = [i for i in idx if lateral(candidates[i], cam) > lateral(ref, cam)]
            elif rel.kind == "behind":
                idx = [i for i in idx if depth(candidates[i], cam) > depth(ref, cam)]
            elif rel.kind == "in_front_of":
                idx = [i for i in idx if depth(candidates[i], cam) < depth(ref, cam)]
            notes.append(f"{rel.describe()}: reference at {np.round(ref.center, 3).tolist()}, {len(idx)} candidate(s) satisfy")
            if not idx:
                return Resolution([], notes, failed=True)
        elif rel.kind not in SUPERLATIVES:
            notes.append(f"unknown relation {rel.kind!r} ignored")
    sups = [r for r in relations if r.kind in SUPERLATIVES]
    if sups:
        kinds: list[SuperlativeKind] = [k for k in (r.kind for r in sups) if is_superlative(k)]
        idx.sort(key=lambda i: tuple(superlative_key(k, candidates[i], cam) for k in kinds))
        rank = sups[0].rank
        if rank > len(idx):
            notes.append(f"{sups[0].describe()}: only {len(idx)} candidate(s)")
            return Resolution([], notes, failed=True)
        winner, geometric = _winner(idx, rank, fit), idx[rank - 1]
        idx = [winner] + [i for i in idx if i != winner]
        notes.append(f"{', '.join(r.describe() for r in sups)}: chose {rank} of {len(idx)} by 3D geometry"
                     + ("" if winner == geometric else ", weighed by how well each fits the query"))
    elif refs:
        idx.sort(key=lambda i: min(_xy_gap(candidates[i], r) for r in refs))
        winner = _winner(idx, 1, fit)
        idx = [winner] + [i for i in idx if i != winner]
    return Resolution(idx, notes)


def _winner(order: list[int], rank: int, fit: npt.NDArray[np.float64] | None) -> int:
    """The ``rank``-th of ``order``, or with ``fit`` the one most probably the ``rank``-th that fits (ties: the
    earlier in the order)."""
    if fit is None:
        return order[rank - 1]
    chance = nth_target_probabilities(fit[order], rank)
    return order[int(np.argmax(chance))]
