"""What :func:`~perception.proposals.propose_objects` returns: the proposals and the display cloud."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from core.detection import ObjectProposal
from perception.proposals.plane import Plane


@dataclass
class ProposalSet:
    """What :func:`~perception.proposals.propose_objects` found.

    scene_points / scene_colors / scene_segment: a subsample (at most ``max_scene_points``) of all
    valid points for display, with the proposal id of each point or -1. table_plane: (a, b, c, d) with
    a*x + b*y + c*z + d = 0, unit normal pointing up, or None if no table was found. timings_ms: the
    time each step took (ms), by step name, and the total.
    """

    proposals: list[ObjectProposal]
    scene_points: npt.NDArray[np.float64]
    scene_colors: npt.NDArray[np.uint8]
    scene_segment: npt.NDArray[np.int32]
    table_plane: Plane | None
    timings_ms: dict[str, float] = field(default_factory=dict)
    noise_sigma: float = 0.0
    """Measured spread (m) of the table points' heights; above ``noise_floor`` the noise-aware steps ran."""
    table_rgb: tuple[float, float, float] | None = None
    """The median colour (0-255) of the pixels on the table plane; None without a table."""

    def __len__(self) -> int:
        return len(self.proposals)


def empty_proposal_set(plane: Plane | None = None) -> ProposalSet:
    """A set with no proposals and no scene points."""
    return ProposalSet(
        proposals=[],
        scene_points=np.zeros((0, 3), np.float64),
        scene_colors=np.zeros((0, 3), np.uint8),
        scene_segment=np.zeros((0,), np.int32),
        table_plane=plane,
    )


def display_subsample(n_points: int, max_points: int) -> npt.NDArray[np.int64]:
    """Indices of at most ``max_points`` of ``n_points`` points, evenly spaced in image order: as
    uniform over the scene as a random draw, without permuting every point (when n_points exceeds
    max_points the step exceeds 1, so no index repeats)."""
    if n_points > max_points:
        return np.linspace(0, n_points - 1, max_points).astype(np.int64)
    return np.arange(n_points)
