"""Dataclasses that cross perception's border: proposals, detections, the parsed query."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np
import numpy.typing as npt

from core.vocabulary import SuperlativeKind, is_superlative


def touches_image_edge(mask: npt.NDArray[np.bool_]) -> bool:
    """Whether a mask reaches the image's edge: the object is (or may be) cut by the camera's border, and
    what is measured from the mask (its 3D box, its grasps) sees only the part in view."""
    return bool(mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())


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


BinaryRelationKind = Literal["left_of", "right_of", "next_to", "behind", "in_front_of"]
"""Relations that need a reference object, named by ``Relation.reference``."""
RegionRelationKind = Literal["in"]
"""``Relation.region`` names a known place, e.g. "tray"."""
RelationKind = Literal[SuperlativeKind, BinaryRelationKind, RegionRelationKind]
"""Every relation kind: the superlatives (rank among the candidates; ``rank`` 2 = "second ..."), the
binary relations and the region relation."""

RELATION_KINDS: tuple[RelationKind, ...] = get_args(RelationKind)
BINARY_RELATIONS: tuple[BinaryRelationKind, ...] = get_args(BinaryRelationKind)

_ORDINAL_NAMES = {1: "", 2: "2nd ", 3: "3rd "}


@dataclass(frozen=True)
class Relation:
    """One spatial constraint geometry resolves (the model never sees it).

    kind: one of :data:`RELATION_KINDS`. rank: 1-based position in the kind's ordering ("the second
    mug from the left" -> leftmost, rank 2). reference: the phrase naming the other object of a binary
    relation ("left of the red mug" -> "the red mug"), parsed again by the detector. region: the named
    place of ``in`` ("tray").
    """

    kind: RelationKind
    rank: int = 1
    reference: str | None = None
    region: str | None = None

    def describe(self) -> str:
        if self.kind == "in":
            return f"in: {self.region}"
        if self.reference is not None:
            return f"{self.kind.replace('_', ' ')}: {self.reference}"
        prefix = _ORDINAL_NAMES.get(self.rank, f"{self.rank}th ")
        return f"{prefix}{self.kind}"


@dataclass
class QueryParse:
    """A query split into what the model must recognise and what geometry must resolve.

    relations: display names of the relations (e.g. "leftmost", "2nd leftmost", "left of: mug",
    "in: tray"), in query order. spatial: the same relations as structured :class:`Relation` values
    (what the detector resolves); empty when the parse was built by hand from names only, in which case
    the plain superlative names in ``relations`` still apply.
    """

    text: str
    target_phrase: str
    relations: list[str] = field(default_factory=list)
    spatial: list[Relation] = field(default_factory=list)

    def describe(self) -> str:
        rel = ", ".join(self.relations) if self.relations else "none"
        return f"target: '{self.target_phrase}' | relations: {rel}"

    def structured(self) -> list[Relation]:
        """The structured relations (falls back to the superlative names in ``relations``)."""
        if self.spatial:
            return list(self.spatial)
        return [Relation(r) for r in self.relations if is_superlative(r)]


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
    relation_notes: list[str] = field(default_factory=list)
    """How each relation was resolved (or why it could not be): for the GUI and the recording."""
    encoder_passes: int = 0
    """Image-encoder forward passes this result cost (shared by the results of one detect_many call)."""
    closest: list[tuple[str, float]] = field(default_factory=list)
    """When nothing clears the threshold: the proposals nearest the query, best first, each as (what the
    model would call it, e.g. "red mug"; its score for the query), so the operator can rephrase. Empty
    when something matched, nothing was seen or the model cannot name proposals."""

    white_balance_gains: tuple[float, float, float] | None = None
    """The (r, g, b) gains the detector corrected the camera's exposure and colour cast by, read from the
    table (``perception.white_balance``); None when none was applied."""

    def closest_text(self) -> str:
        """"red mug 0.31, blue cube 0.12" (empty when :attr:`closest` is)."""
        return ", ".join(f"{name} {score:.2f}" for name, score in self.closest)

    def white_balance_text(self) -> str:
        """"Exposure corrected from the table: gains r 2.00, g 1.98, b 2.01." (empty when none was applied)."""
        if self.white_balance_gains is None:
            return ""
        r, g, b = self.white_balance_gains
        return f"Exposure corrected from the table: gains r {r:.2f}, g {g:.2f}, b {b:.2f}."

    def edge_text(self) -> str:
        """A warning when the best detection is cut by the image's edge (empty otherwise): its box and its
        grasps come from the part in view only."""
        best = self.best
        if best is None or not touches_image_edge(best.proposal.mask):
            return ""
        return "The best match is cut by the image's edge: its box and grasps see only the part in view."

    @property
    def best(self) -> Detection | None:
        return self.detections[0] if self.detections else None

    def detection_at_pixel(self, u: float, v: float) -> int | None:
        """Index of the detection whose mask covers image pixel (u, v) (column, row), else None."""
        col, row = round(u), round(v)
        for index, detection in enumerate(self.detections):
            mask = detection.proposal.mask
            if 0 <= row < mask.shape[0] and 0 <= col < mask.shape[1] and mask[row, col]:
                return index
        return None
