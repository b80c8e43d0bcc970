"""Noisy frames: removing the clusters, and the pixels stuck to clusters, that are bumps of the depth
noise on bare table rather than objects.

The noise field lifts patches of bare table above any per-pixel margin (its tails reach 4 sigma), but a
patch is only a few coarse cells wide, so its height averaged over a ``core_window`` window falls back
towards the table while an object's stays near its real height. And depth noise does not change the
image, so a bump looks exactly like the table around it, while an object (even a thin one) does not.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from perception.proposals.arrays import members_by_label
from perception.proposals.config import ProposalConfig
from perception.proposals.noise import NoiseEvidence


def drop_noise_clusters(
    evidence: NoiseEvidence,
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    rgb: npt.NDArray[np.uint8],
    shape: tuple[int, int],
    config: ProposalConfig,
) -> None:
    """Unlabel (in place) the clusters that are bumps of the depth noise on bare table, and the
    table-like pixels stuck to the clusters that stay (:func:`_prune_table_pixels`).

    A cluster stays when it holds ``core_min_pixels`` pixels whose window-averaged height clears the
    strict core threshold (``evidence.core_strict``), or, for thin objects, the lenient one (or a median
    raw height above ``core_sigmas`` sigmas) when its colour differs from the table's around it by
    more than ``core_contrast``."""
    h, w = shape
    height, mean, sigma = evidence.height, evidence.window_mean, evidence.sigma
    lab_idx = np.flatnonzero(labels_full >= 0)
    if len(lab_idx) == 0:
        return
    table = evidence.near_table & (labels_full < 0)
    n_labels = int(labels_full.max()) + 1
    lab_of, mean_of = labels_full[lab_idx], mean[lab_idx]
    strong = np.bincount(lab_of[mean_of > evidence.core_strict], minlength=n_labels)
    fair = np.bincount(lab_of[mean_of > evidence.core_lenient], minlength=n_labels)
    rgb_flat = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
    unlabeled_table = np.zeros(h * w, dtype=bool)
    unlabeled_table[flat_idx[table]] = True
    drop: list[int] = []
    members = members_by_label(lab_idx, lab_of)
    for lab_id, idx in members.items():
        if strong[lab_id] >= config.core_min_pixels:
            continue
        # A thin object (a stick, a domino) has too few pixels whose window holds enough of it, but
        # stands clearly above the table pixel by pixel.
        thin = float(np.nanmedian(height[idx])) > config.core_sigmas * sigma if len(idx) else False
        if fair[lab_id] < config.core_min_pixels and not thin:
            drop.append(int(lab_id))
            continue
        # Thin candidate: keep it only if it does not look like the table around it.
        pix = flat_idx[idx]
        # Per pixel, the distance to the nearest colour of the table around it (the table's shading
        # varies across the image, so no single table colour): a bump's pixels all have a twin.
        around = _table_colours_around(pix, rgb_flat.reshape(h, w, 3), unlabeled_table.reshape(h, w))
        if around is None:
            continue
        gap, _ = KDTree(around).query(rgb_flat[pix].astype(np.float64), k=1)
        if float(np.median(gap)) < config.core_contrast:
            drop.append(int(lab_id))
    _prune_table_pixels(evidence, flat_idx, labels_full, members, rgb_flat, unlabeled_table, (h, w), drop, config)
    if drop:
        labels_full[np.isin(labels_full, drop)] = -1


def _table_colours_around(
    pix: npt.NDArray[np.int64], rgb_img: npt.NDArray[np.uint8], table_img: npt.NDArray[np.bool_], pad: int = 10, gap: int = 4
) -> npt.NDArray[np.float64] | None:
    """Colours of the table pixels around a cluster's pixels (flat indices ``pix``): within ``pad``
    pixels of its box but at least ``gap`` pixels from the cluster itself (its own edge pixels that
    fell below the margin are not table). None when fewer than 20."""
    h, w = table_img.shape
    vv, uu = np.divmod(pix, w)
    v0, v1 = max(0, int(vv.min()) - pad), min(h, int(vv.max()) + pad + 1)
    u0, u1 = max(0, int(uu.min()) - pad), min(w, int(uu.max()) + pad + 1)
    own = np.zeros((v1 - v0, u1 - u0), np.uint8)
    own[vv - v0, uu - u0] = 1
    near = cv2.dilate(own, np.ones((2 * gap + 1, 2 * gap + 1), np.uint8)) > 0
    ring = table_img[v0:v1, u0:u1] & ~near
    if ring.sum() < 20:
        return None
    return rgb_img[v0:v1, u0:u1][ring].astype(np.float64)


def _prune_table_pixels(
    evidence: NoiseEvidence,
    flat_idx: npt.NDArray[np.int64],
    labels_full: npt.NDArray[np.int64],
    members: dict[int, npt.NDArray[np.int64]],
    rgb_flat: npt.NDArray[np.uint8],
    table_pixels: npt.NDArray[np.bool_],
    shape: tuple[int, int],
    dropped: list[int],
    config: ProposalConfig,
) -> None:
    """Unlabel (in place) the pixels of a kept cluster that are a bump of the noise stuck to it: the
    table's colour (within ``core_contrast`` of the table around the cluster) and no height evidence
    (below ``core_sigmas`` noise sigmas, raw, and below the strict core threshold, window-averaged). An
    object's own pixels have one or the other; only a table-coloured object's lowest band can lose
    pixels."""
    h, w = shape
    height, mean = evidence.height, evidence.window_mean
    rgb_img = rgb_flat.reshape(h, w, 3)
    table_img = table_pixels.reshape(h, w)
    for lab, sel in members.items():
        if lab in dropped:
            continue
        cand = sel[(height[sel] < config.core_sigmas * evidence.sigma) & (mean[sel] < evidence.core_strict)]
        if len(cand) < 3:
            continue
        around = _table_colours_around(flat_idx[sel], rgb_img, table_img)
        if around is None:
            continue
        gap, _ = KDTree(around).query(rgb_flat[flat_idx[cand]].astype(np.float64), k=1)
        labels_full[cand[gap < config.core_contrast]] = -1
