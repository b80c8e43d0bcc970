"""Splitting clusters of touching objects along depth jumps, chromaticity edges and concave creases.

DBSCAN joins objects that touch. Inside each cluster's image mask, pixels next to a depth discontinuity
or a chromaticity edge are marked; the connected parts of what is left that are big enough become seed
parts, parts of one colour are grouped again (a depth jump also runs inside one object, such as a mug's
inside seen past its rim), and every pixel of the cluster joins the group whose seed points are nearest.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import KDTree

from core.frames import RGBDFrame
from perception.proposals.arrays import present_labels
from perception.proposals.config import ProposalConfig
from perception.proposals.footprint import footprint_overlap
from perception.proposals.merge import DARK_TOTAL
from perception.proposals.scale import min_pixels

SEED_MAX_POINTS = 3000
"""Each seed part vouches for its pixels with an evenly spaced sample of at most this many points."""

@dataclass(frozen=True)
class _Patch:
    """One cluster's pixels cut out of the image: its bounding box at (v0, u0), the pixel coordinates
    (vv, uu) of its points, the mask, the depth (NaN off the mask), the chromaticity, and where the
    chromaticity is defined (on the mask and bright enough)."""

    v0: int
    u0: int
    vv: npt.NDArray[np.int64]
    uu: npt.NDArray[np.int64]
    mask: npt.NDArray[np.bool_]
    depth: npt.NDArray[np.float64]
    chroma: npt.NDArray[np.float64]
    chroma_ok: npt.NDArray[np.bool_]


def split_touching(
    frame: RGBDFrame,
    flat_idx: npt.NDArray[np.int64],
    pts: npt.NDArray[np.float64],
    labels_full: npt.NDArray[np.int64],
    shape: tuple[int, int],
    config: ProposalConfig,
    depth: npt.NDArray[np.floating] | None = None,
    noisy: bool = False,
    areas: npt.NDArray[np.float64] | None = None,
) -> None:
    """Split (in place) clusters that hold several touching objects; new parts get new labels.

    Pixels next to a depth jump (``split_depth_jump``) or a chromaticity edge (``split_chroma_jump``)
    are edges; the connected parts of the rest holding at least ``split_min_fraction`` of the cluster
    (and cover ``min_object_area``: ``areas``, each point's pixel footprint; without them
    ``min_object_pixels`` pixels) are seeds. Chromaticity (colour with brightness divided out) changes
    between two differently coloured objects but not across the shaded faces of one. Seeds whose
    median chromaticities agree are grouped again and seeds too dark to have a colour join the largest
    group, unless they stand apart in the horizontal plane (``split_same_colour``). Objects of one
    colour that touch without a depth jump (a cube against a taller box behind it) meet at a concave
    crease, marked too when ``split_concave_deg`` is set (:func:`concave_creases`; noise-free frames
    only: noisy normals crease everywhere). Limitation: a same-coloured object stacked on a larger
    one, and black objects, stay one proposal. depth: the depth image to use (default the frame's).
    """
    _, w = shape
    cam = np.asarray(frame.cam_to_world, dtype=np.float64)[:3, 3]
    next_label = int(labels_full.max()) + 1
    depth_full = np.asarray(frame.depth if depth is None else depth)
    rgb_full = np.asarray(frame.rgb)
    for lab in present_labels(labels_full):
        sel = np.flatnonzero(labels_full == lab)
        least = config.min_object_pixels if areas is None else min_pixels(areas[sel], config)
        min_part = max(least, int(config.split_min_fraction * len(sel)))
        if len(sel) < 2 * min_part:
            continue
        patch = _cut_patch(flat_idx[sel], w, depth_full, rgb_full)
        edge = _edges(patch, config)
        if config.split_concave_deg > 0 and not noisy:
            cloud = np.full((*patch.mask.shape, 3), np.nan)
            cloud[patch.vv - patch.v0, patch.uu - patch.u0] = pts[sel]
            edge |= concave_creases(cloud, cam, config.split_concave_deg)
        split = _split_cluster(patch, edge, pts[sel], min_part, config)
        if split is None:
            continue
        group_of_point, n_groups = split
        for k in range(1, n_groups):
            labels_full[sel[group_of_point == k]] = next_label
            next_label += 1


def _cut_patch(
    pix: npt.NDArray[np.int64], width: int, depth_full: npt.NDArray[np.floating], rgb_full: npt.NDArray[np.uint8]
) -> _Patch:
    """The :class:`_Patch` of the pixels with flat indices ``pix`` in an image ``width`` wide."""
    vv, uu = np.divmod(pix, width)
    v0, u0 = int(vv.min()), int(uu.min())
    hh, ww = int(vv.max()) - v0 + 1, int(uu.max()) - u0 + 1
    m = np.zeros((hh, ww), dtype=bool)
    m[vv - v0, uu - u0] = True
    z = np.where(m, depth_full[v0 : v0 + hh, u0 : u0 + ww].astype(np.float64), np.nan)
    rgb = rgb_full[v0 : v0 + hh, u0 : u0 + ww].astype(np.float64)
    total = rgb.sum(axis=-1)
    chroma = rgb[..., :2] / np.maximum(total, 1e-6)[..., None]
    chroma_ok = m & (total > DARK_TOTAL)
    return _Patch(v0=v0, u0=u0, vv=vv, uu=uu, mask=m, depth=z, chroma=chroma, chroma_ok=chroma_ok)


def _edges(patch: _Patch, config: ProposalConfig) -> npt.NDArray[np.bool_]:
    """The patch's pixels next to a depth jump (more than ``split_depth_jump`` + 1% of the depth) or a
    chromaticity edge (more than ``split_chroma_jump``, where both sides have a chromaticity)."""
    z, chroma, chroma_ok = patch.depth, patch.chroma, patch.chroma_ok
    edge = np.zeros(patch.mask.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            za, zb = (z[1:, :], z[:-1, :]) if axis == 0 else (z[:, 1:], z[:, :-1])
            ca, cb = (chroma[1:, :], chroma[:-1, :]) if axis == 0 else (chroma[:, 1:], chroma[:, :-1])
            oka, okb = (chroma_ok[1:, :], chroma_ok[:-1, :]) if axis == 0 else (chroma_ok[:, 1:], chroma_ok[:, :-1])
            jump = np.abs(za - zb) > config.split_depth_jump + 0.01 * np.fmin(za, zb)
            cjump = oka & okb & (np.linalg.norm(ca - cb, axis=-1) > config.split_chroma_jump)
            e = np.nan_to_num(jump, nan=False).astype(bool) | cjump
            if axis == 0:
                edge[1:, :] |= e
                edge[:-1, :] |= e
            else:
                edge[:, 1:] |= e
                edge[:, :-1] |= e
    return edge


def _split_cluster(
    patch: _Patch,
    edge: npt.NDArray[np.bool_],
    points: npt.NDArray[np.float64],
    min_part: int,
    config: ProposalConfig,
) -> tuple[npt.NDArray[np.int64], int] | None:
    """(per point of the cluster (``points``, in the patch's pixel order) the group it joins, the
    number of groups); group 0, the biggest part's, keeps the cluster's label. None when the cluster
    stays whole."""
    if not edge.any():
        return None
    edge = cv2.dilate(edge.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    interior = (patch.mask & ~edge).astype(np.uint8)
    n, component_image = cv2.connectedComponents(interior, connectivity=4)
    comp = np.asarray(component_image, dtype=np.int32)  # already int32 (CV_32S): no copy
    if n <= 2:
        return None
    sizes = np.bincount(comp[interior > 0], minlength=n)
    seeds = [c for c in range(1, n) if sizes[c] >= min_part]
    if len(seeds) < 2:
        return None
    comp_of_point = comp[patch.vv - patch.v0, patch.uu - patch.u0]
    groups = _colour_groups(patch, comp, comp_of_point, sizes, seeds, points, min_part, config)
    if len(groups) < 2:
        return None
    group_of = {seeds[k]: gi for gi, g in enumerate(groups) for k in g}
    # Each cluster pixel joins the seed part with the nearest 3D point.
    seed_pts, seed_lab = [], []
    for c in seeds:
        idx = np.flatnonzero(comp_of_point == c)
        if len(idx) > SEED_MAX_POINTS:
            idx = idx[np.linspace(0, len(idx) - 1, SEED_MAX_POINTS).astype(np.int64)]
        seed_pts.append(points[idx])
        seed_lab.append(np.full(len(idx), group_of[c]))
    tree = KDTree(np.concatenate(seed_pts))
    _, nn = tree.query(points, k=1)
    return np.concatenate(seed_lab)[nn], len(groups)


def _colour_groups(
    patch: _Patch,
    comp: npt.NDArray[np.int32],
    comp_of_point: npt.NDArray[np.int32],
    sizes: npt.NDArray[np.int64],
    seeds: list[int],
    points: npt.NDArray[np.float64],
    min_part: int,
    config: ProposalConfig,
) -> list[list[int]]:
    """The seed parts (indices into ``seeds``) grouped into objects, biggest part first.

    Parts of one colour are one object (a mug's inside seen past its rim, a duck's head over its body:
    depth jumps inside one object); parts too dark to have a colour join the biggest group. With
    ``split_same_colour``, a part of a group's colour joins it only when it stands over the group's
    footprint (:func:`footprint_overlap` at least ``same_colour_overlap``); beside it, behind or in
    front of it, it is another object."""
    chroma, chroma_ok = patch.chroma, patch.chroma_ok
    med: list[npt.NDArray[np.float64] | None] = []
    for c in seeds:
        ok = (comp == c) & chroma_ok
        med.append(np.median(chroma[ok], axis=0) if ok.sum() >= min_part // 2 else None)
    part_xy = {c: points[comp_of_point == c, :2] for c in seeds} if config.split_same_colour else {}
    groups: list[list[int]] = []
    for k in sorted(range(len(seeds)), key=lambda k: -sizes[seeds[k]]):
        med_k = med[k]
        if med_k is None:  # no colour to tell it apart: part of the biggest group
            if not groups:
                groups.append([])
            groups[0].append(k)
            continue
        for g in groups:
            ref = next((med[j] for j in g if med[j] is not None), None)
            if ref is None or np.linalg.norm(med_k - ref) < config.split_chroma_jump:
                if config.split_same_colour and ref is not None:
                    group_xy = np.concatenate([part_xy[seeds[j]] for j in g])
                    if footprint_overlap(part_xy[seeds[k]], group_xy) < config.same_colour_overlap:
                        continue
                g.append(k)
                break
        else:
            groups.append([k])
    return groups


def concave_creases(cloud: npt.NDArray[np.float64], camera: npt.NDArray[np.float64], angle_deg: float, step: int = 2) -> npt.NDArray[np.bool_]:
    """Pixels of a (H, W, 3) world point image (NaN: not the object) on a concave crease: neighbours
    ``step`` pixels apart whose surface normals (from central differences, facing the camera) differ by
    more than ``angle_deg`` and turn towards each other, (n_q - n_p) . (x_q - x_p) < 0, as where a cube
    meets the box it is pushed against. A box's own edges are convex and are not marked."""
    h, w = cloud.shape[:2]
    out = np.zeros((h, w), dtype=bool)
    s = int(step)
    if h <= 2 * s or w <= 2 * s:
        return out
    du = np.full_like(cloud, np.nan)
    dv = np.full_like(cloud, np.nan)
    du[:, s:-s] = cloud[:, 2 * s :] - cloud[:, : -2 * s]
    dv[s:-s, :] = cloud[2 * s :, :] - cloud[: -2 * s, :]
    n = np.cross(du, dv)
    with np.errstate(invalid="ignore", divide="ignore"):
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        facing = np.sum(n * (camera - cloud), axis=-1) < 0
    n[facing] *= -1.0
    cos_max = np.cos(np.deg2rad(angle_deg))
    with np.errstate(invalid="ignore"):
        for axis in (0, 1):
            if axis == 0:
                na, nb, xa, xb = n[s:], n[:-s], cloud[s:], cloud[:-s]
            else:
                na, nb, xa, xb = n[:, s:], n[:, :-s], cloud[:, s:], cloud[:, :-s]
            cos = np.sum(na * nb, axis=-1)
            turn = np.sum((na - nb) * (xa - xb), axis=-1)
            crease = np.nan_to_num((cos < cos_max) & (turn < 0), nan=False).astype(bool)
            if axis == 0:
                out[s:] |= crease
                out[:-s] |= crease
            else:
                out[:, s:] |= crease
                out[:, :-s] |= crease
    return out
