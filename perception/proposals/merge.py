"""Merging fragments: a small cluster joins a bigger one of the same colour nearby (a mug's handle
seen apart from its body)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from perception.proposals.arrays import take_rows
from perception.proposals.config import ProposalConfig

DARK_TOTAL = 90.0
"""Pixels whose r+g+b (0-765) is at most this are too dark to have a chromaticity."""

TREE_MAX_POINTS = 1500
"""A cluster's distance test runs on an evenly spaced sample of at most this many of its points."""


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

    Smallest first, each cluster joins the biggest cluster it is a fragment of: fewer pixels than
    ``merge_max_fraction`` of it, the same colour (chromaticities within ``split_chroma_jump``, or both
    too dark to have one) and a point within ``merge_distance`` of one of its points."""
    labs, counts = np.unique(labels_full[labels_full >= 0], return_counts=True)
    if len(labs) < 2:
        return
    members = {int(lab): np.flatnonzero(labels_full == lab) for lab in labs}
    chroma = {lab: chromaticity(take_rows(cols, idx)) for lab, idx in members.items()}
    trees: dict[int, KDTree] = {}

    def tree_of(lab: int) -> KDTree:
        # Built only for pairs that pass the size and colour tests (most frames have none).
        if lab not in trees:
            idx = members[lab]
            sample = idx[np.linspace(0, len(idx) - 1, min(len(idx), TREE_MAX_POINTS)).astype(np.int64)]
            trees[lab] = KDTree(take_rows(pts, sample))
        return trees[lab]

    size = dict(zip((int(v) for v in labs), (int(c) for c in counts), strict=True))
    for small in sorted(size, key=lambda lab: size[lab]):
        chroma_s = chroma[small]
        best = None
        for big in sorted(size, key=lambda lab: size[lab], reverse=True):
            if big == small or size[small] >= config.merge_max_fraction * size[big]:
                continue
            chroma_b = chroma[big]
            if (chroma_s is None) != (chroma_b is None):
                continue
            if chroma_s is not None and chroma_b is not None and np.linalg.norm(chroma_s - chroma_b) >= config.split_chroma_jump:
                continue
            if tree_of(small).sparse_distance_matrix(tree_of(big), config.merge_distance, output_type="ndarray").size:
                best = big
                break
        if best is not None:
            labels_full[members[small]] = best
            members[best] = np.concatenate([members[best], members.pop(small)])
            trees.pop(best, None)  # rebuilt from the merged points when next needed
            size[best] += size.pop(small)
