"""Dataclasses that cross perception's border: proposals, detections, the parsed query."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt


@dataclass
class ObjectProposal:
    """One object found by geometry in an RGB-D frame (no naming yet).

    mask: (H, W) bool image mask. box_xyxy: 2D box in pixels (x0, y0, x1, y1), inclusive-exclusive.
    points / colors: the object's cloud in the world frame (N, 3) float64 / (N, 3) uint8.
    center / extents / rotation: oriented 3D box (world frame); extents are full side lengths,
    rotation columns are the box axes.
    """

    proposal_id: int
    mask: npt.NDArray[np.bool_]
    box_xyxy: tuple[int, int, int, int]
    points: npt.NDArray[np.float64]
    colors: npt.NDArray[np.uint8]
    center: npt.NDArray[np.float64]
    extents: npt.NDArray[np.float64]
    rotation: npt.NDArray[np.float64]

    @property
    def pixel_count(self) -> int:
        return int(self.mask.sum())

    @property
    def top_z(self) -> float:
        return float(self.points[:, 2].max()) if len(self.points) else float(self.center[2])


@dataclass
class QueryParse:
    """A query split into what the model must recognise and what geometry must resolve."""

    text: str
    target_phrase: str
    relations: list[str] = field(default_factory=list)

    def describe(self) -> str:
        rel = ", ".join(self.relations) if self.relations else "none"
        return f"target: '{self.target_phrase}' | relations: {rel}"


@dataclass
class Detection:
    """A proposal named by the vision-language model for one query.

    score: calibrated in [0, 1] (comparable across queries); similarity: the raw cosine.
    """

    proposal: ObjectProposal
    query: str
    score: float
    similarity: float

    @property
    def label(self) -> str:
        return f"{self.query} {self.score:.2f}"


@dataclass
class DetectionResult:
    """Everything one Detect press produced, ranked best first (detections above threshold only)."""

    parse: QueryParse
    detections: list[Detection]
    proposals: list[ObjectProposal]
    scene_points: npt.NDArray[np.float64]
    scene_colors: npt.NDArray[np.uint8]
    scene_segment: npt.NDArray[np.int32]
    threshold: float
    backend: str
    timings_ms: dict[str, float] = field(default_factory=dict)
    all_scores: list[Detection] = field(default_factory=list)

    @property
    def best(self) -> Detection | None:
        return self.detections[0] if self.detections else None
