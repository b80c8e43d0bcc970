"""Crafted point clouds for the grasp tests: the surface of a box, a flat table patch (z = 0)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def box_surface(
    center: Sequence[float] | np.ndarray, size: float | Sequence[float] | np.ndarray, spacing: float = 0.0025
) -> np.ndarray:
    """Points on the six faces of an axis-aligned box (size: full extents, one number for a cube)."""
    center = np.asarray(center, float)
    sx, sy, sz = np.broadcast_to(np.asarray(size, float), (3,))

    def grid(a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
        u = np.linspace(-a / 2, a / 2, max(2, round(a / spacing) + 1))
        v = np.linspace(-b / 2, b / 2, max(2, round(b / spacing) + 1))
        uu, vv = np.meshgrid(u, v)
        return uu.ravel(), vv.ravel()

    faces = []
    for sign in (-1, 1):
        x, y = grid(sx, sy)
        faces.append(np.c_[x, y, np.full_like(x, sign * sz / 2)])
        x, z = grid(sx, sz)
        faces.append(np.c_[x, np.full_like(x, sign * sy / 2), z])
        y, z = grid(sy, sz)
        faces.append(np.c_[np.full_like(y, sign * sx / 2), y, z])
    return np.vstack(faces) + center


def table_points(half: float = 0.3, spacing: float = 0.01, center: Sequence[float] = (0.5, 0.0)) -> np.ndarray:
    """A square grid of table-top points at z = 0, ``2 * half`` wide, centred on ``center`` (x, y)."""
    u = np.arange(-half, half + 1e-9, spacing)
    xx, yy = np.meshgrid(u + center[0], u + center[1])
    return np.c_[xx.ravel(), yy.ravel(), np.zeros(xx.size)]
