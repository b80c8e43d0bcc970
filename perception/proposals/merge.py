"""Merging fragments: a small cluster joins a bigger one of the same colour nearby (a mug's handle
seen apart from its body; a sliver from a little farther), and so does a part of any size that stands
over the other's footprint (a duck's head over its body)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from perception.proposals.arrays import take_rows
from perception.proposals.config import ProposalConfig
from perception.proposals.footprint import footprint_overlap

DARK_TOTAL = 90.0
"""Pixels whose r+g+b (0-765) is at most this are too dark to have a chromaticity."""


def chromaticity(cols: npt.NDArray[np.uint8]) -> npt.NDArray[np.float64] | None:
    """Median chromaticity (r, g of r+g+b normalised) of the pixels bright enough to have one; None
    when fewer than 10 are."""
    c = cols.astype(np.float64)
    total = c.sum(axis=1)
    ok = total > DARK_TOTAL
    if ok.sum() < 10:
        return None
    return np.median(c[ok, :2] / total[ok, None], axis=0)


def merge_fragments(
    pts: npt.NDArray[np.float64], cols: npt.NDArray[np.uint8], labels_full: npt.NDArray[np.int64], config: ProposalConfig
) -> None:
    """Relabel (in place) small clusters that are fragments of a bigger same-coloured neighbour.

    Smallest first, each cluster joins the biggest cluster it is a fragment of: the same colour
    (chromaticities within ``split_chroma_jump``, or both too dark to have one), and either fewer pixels
    than ``merge_max_fraction`` of it with a point within ``merge_distance`` of one of its points (within
    ``merge_sliver_distance`` for fewer than ``merge_sliver_fraction``), or one
    standing over the other's footprint (``same_colour_overlap``, :func:`footprint_overlap`) within
    ``merge_distance`` of it on the table and with heights no more than ``merge_distance`` apart: a duck's
    head over its body, which DBSCAN parts at the hidden neck, where two objects of one colour side by
    side never share a footprint. For a part over another the distance is measured in the table's plane
    and in height apart, since a camera above sees nothing of what the upper part hides beneath it (the
    neck), so the nearest points it does see can be farther apart than the parts are."""
    labs, counts = np.unique(labels_full[labels_full >= 0], return_counts=True)
    if len(labs) < 2:
        return
    members = {int(lab): np.flatnonzero(labels_full == lab) for lab in labs}
    chroma = {lab: chromaticity(take_rows(cols, idx)) for lab, idx in members.items()}
    def within_reach(a: int, b: int, dims: int = 3, d: float = config.merge_distance) -> bool:
        # Exact: only the points of each inside the other's box grown by the distance can be that near,
        # so the test runs on those (a subsample's spacing would add to the distance it measures).
        # dims 2: in the table's plane (x, y) only.
        pa, pb = take_rows(pts, members[a])[:, :dims], take_rows(pts, members[b])[:, :dims]
        pb = pb[np.all((pb >= pa.min(axis=0) - d) & (pb <= pa.max(axis=0) + d), axis=1)]
        if not len(pb):
            return False
        pa = pa[np.all((pa >= pb.min(axis=0) - d) & (pa <= pb.max(axis=0) + d), axis=1)]
        if not len(pa):
            return False
        dist, _ = KDTree(pb).query(pa, k=1, distance_upper_bound=d)
        return bool(np.isfinite(dist).any())

    def heights_meet(a: int, b: int) -> bool:
        za, zb = take_rows(pts, members[a])[:, 2], take_rows(pts, members[b])[:, 2]
        return max(za.min(), zb.min()) - min(za.max(), zb.max()) <= config.merge_distance

    def stacked(a: int, b: int) -> bool:
        # Either part over the other's footprint: solid objects side by side never share one.
        xy_a, xy_b = take_rows(pts, members[a])[:, :2], take_rows(pts, members[b])[:, :2]
        overlap = max(footprint_overlap(xy_a, xy_b), footprint_overlap(xy_b, xy_a))
        return overlap >= config.same_colour_overlap

    size = dict(zip((int(v) for v in labs), (int(c) for c in counts), strict=True))
    for small in sorted(size, key=lambda lab: size[lab]):
        chroma_s = chroma[small]
        best = None
        for big in sorted(size, key=lambda lab: size[lab], reverse=True):
            if big == small or size[big] < size[small]:
                continue
            chroma_b = chroma[big]
            if (chroma_s is None) != (chroma_b is None):
                continue
            if chroma_s is not None and chroma_b is not None and np.linalg.norm(chroma_s - chroma_b) >= config.split_chroma_jump:
                continue
            if size[small] < config.merge_max_fraction * size[big] and within_reach(small, big):
                best = big
                break
            if (size[small] < config.merge_sliver_fraction * size[big]
                    and within_reach(small, big, d=config.merge_sliver_distance)):
                best = big
                break
            if heights_meet(small, big) and within_reach(small, big, dims=2) and stacked(small, big):
                best = big
                break
        if best is not None:
            labels_full[members[small]] = best
            members[best] = np.concatenate([members[best], members.pop(small)])
            size[best] += size.pop(small)
