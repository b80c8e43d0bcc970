"""Checks the session runs on everything it is handed.

Every session command takes input from outside (a browser, a script, a fuzzer): these helpers turn
anything unacceptable into a sentence for the operator, never an exception from deep inside.

- :func:`index_problem`, :func:`seed_problem`, :func:`number_problem`, :func:`text_problem`,
  :func:`rigid_transform_problem`: None when the value is fine, else why not.

The bounds shared with the gate's screening (how far a pose may be) are defined once, in
:mod:`access.limits`. No heavy imports: the CLI uses these too.
"""

from __future__ import annotations

import math
import numbers
import unicodedata

import numpy as np

from access import MAX_POSE_DISTANCE_M

MAX_SEED = 2**31 - 1
"""Scene seeds are 31-bit (what the Random scene button draws)."""
MAX_INDEX = 1_000_000
RIGID_TOLERANCE = 1e-4
"""How far R^T R may be from the identity (and det R from +1) for a pose to count as rigid."""


def index_problem(value: object, what: str) -> str | None:
    """A list index from outside: a whole number (not a bool), not absurdly large."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"{what} must be a whole number, got {_show(value)}."
    if not -MAX_INDEX <= int(value) <= MAX_INDEX:
        return f"{what} {int(value)} does not exist."
    return None


def seed_problem(value: object) -> str | None:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        return f"Seed must be a whole number, got {_show(value)}."
    if int(value) < 0:
        return f"Seed must be a non-negative integer, got {int(value)}."
    if int(value) > MAX_SEED:
        return f"Seed must be at most {MAX_SEED}, got {int(value)}."
    return None


def number_problem(value: object, what: str, low: float | None = None, high: float | None = None) -> str | None:
    """A real number from outside: finite, and within [low, high] when given."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return f"{what} must be a number, got {_show(value)}."
    number = float(value)
    if not math.isfinite(number):
        return f"{what} must be a finite number, got {number}."
    if (low is not None and number < low) or (high is not None and number > high):
        span = f"between {low:g} and {high:g}" if low is not None and high is not None else (
            f"at least {low:g}" if low is not None else f"at most {high:g}"
        )
        return f"{what} must be {span}, got {number:g}."
    return None


def text_problem(value: object, what: str = "The query") -> str | None:
    """Text from outside: a string without control, format or unassigned characters (tabs and
    newlines are fine: they count as spaces)."""
    if not isinstance(value, str):
        return f"{what} must be text, got {_show(value)}."
    for char in value:
        if char in "\t\n\r":
            continue
        category = unicodedata.category(char)
        if category in ("Cc", "Cf", "Cs", "Co", "Cn"):
            return f"{what} contains an invisible or control character (U+{ord(char):04X}): type plain words."
    return None


def rigid_transform_problem(pose: object) -> str | None:
    """A 4x4 pose from outside: finite, bottom row [0 0 0 1], a rotation block that is orthonormal
    with determinant +1 (no scale, shear or mirror), and a position inside the work cell."""
    try:
        matrix = np.asarray(pose, dtype=np.float64)
    except (TypeError, ValueError):
        return "The pose is not a 4x4 matrix of numbers."
    if matrix.shape != (4, 4):
        return f"The pose must be a 4x4 transform, got shape {matrix.shape}."
    if not np.all(np.isfinite(matrix)):
        return "The pose is not a finite 4x4 transform."
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=RIGID_TOLERANCE):
        return "The pose's last row must be [0, 0, 0, 1]."
    rotation = matrix[:3, :3]
    if not np.allclose(rotation.T @ rotation, np.eye(3), atol=RIGID_TOLERANCE):
        return "The pose's rotation is not orthonormal (it scales or shears): not a rigid transform."
    if np.linalg.det(rotation) < 0:
        return "The pose's rotation is a mirror (determinant -1): not a rigid transform."
    if float(np.linalg.norm(matrix[:3, 3])) > MAX_POSE_DISTANCE_M:
        return f"The pose is more than {MAX_POSE_DISTANCE_M:g} m from the work cell."
    return None


def _show(value: object) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."
