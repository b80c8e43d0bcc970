"""A read-only picture of the session at one moment: what the GUI draws from.

``Session.snapshot()`` builds one under the session's lock. Its containers are tuples and
read-only mappings, its arrays read-only views, and the session never mutates the values it holds
(it replaces them), so a snapshot stays the same however long a drawing thread keeps it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from console.events import BusyCommand
from core.cell import Box, PickOutcome, WorkCell
from core.detection import Detection, QueryParse
from core.frames import CameraIntrinsics
from core.grasp import GraspCandidate, PickPhase


@dataclass(frozen=True)
class EpisodeRecord:
    """One executed pick, kept for the 'last episodes' view and the recording summary."""

    episode: int
    query: str
    object_proposal_id: int
    grasp_summary: str
    outcome: PickOutcome
    wall_seconds: float
    object_label: str = ""
    grasp_score: float = 0.0
    adjusted: bool = False
    detect_ms: float = 0.0
    plan_ms: float = 0.0
    object_id: int | None = None
    """The picked object's track id (its colour), when known."""
    recording_step: int | None = None
    """The recording's ``step`` at this episode's Execute (None without a recording): where a
    replay finds it."""


@dataclass(frozen=True)
class CellDescription:
    """What the GUI shows of a work cell that does not change while it lives: its named regions, its
    arm's URDF and joint names, the table's height. Read once per cell, so snapshots never ask it."""

    regions: Mapping[str, Box]
    robot_description: Path
    joint_names: tuple[str, ...]
    table_height: float

    @staticmethod
    def of(cell: WorkCell) -> CellDescription:
        return CellDescription(
            regions=MappingProxyType(dict(cell.named_regions())),
            robot_description=cell.robot_description(),
            joint_names=tuple(cell.joint_names()),
            table_height=float(cell.table_height),
        )


@dataclass(frozen=True)
class CameraView:
    """The last camera frame as the GUI shows it (read-only arrays). live: a frame taken while the
    arm moves (the detections' masks no longer fit it); sim_time_s: when it was taken."""

    rgb: npt.NDArray[np.uint8]
    intrinsics: CameraIntrinsics
    cam_to_world: npt.NDArray[np.float64]
    live: bool = False
    sim_time_s: float = 0.0


@dataclass(frozen=True)
class SessionSnapshot:
    """Everything the console shows, at one moment.

    status: the status line (owned by the session); status_is_error: it says why something was
    refused or failed. busy: the long command running, if any.
    detections / grasps: the current lists, with the selection as indices into them (None: nothing
    selected). scene_points / scene_segments: the scene cloud and each point's segment (object) id,
    -1 for the table and background. regions: the cell's named regions (e.g. "tray") as world boxes.
    robot_description: the arm's URDF. joint_positions: the arm's last known joints.
    scene_colors: each scene point's camera colour (the cloud in true colour). object_ids: proposal
    id -> persistent track id, the id every view colours an object by (:meth:`object_id`).
    table_height: the table top's world z. recording: the session's recording file, if any.
    """

    status: str
    status_is_error: bool
    busy: BusyCommand | None
    phase: PickPhase | None
    seed: int
    threshold: float
    camera: CameraView | None
    parse: QueryParse | None
    detections: tuple[Detection, ...]
    detection_threshold: float | None
    relation_notes: tuple[str, ...]
    selected_detection_index: int | None
    grasps: tuple[GraspCandidate, ...]
    selected_grasp_index: int | None
    grasp_adjusted: bool
    scene_points: npt.NDArray[np.float64]
    scene_segments: npt.NDArray[np.int32]
    episodes: tuple[EpisodeRecord, ...]
    query_history: tuple[str, ...]
    regions: Mapping[str, Box]
    robot_description: Path
    joint_names: tuple[str, ...]
    joint_positions: npt.NDArray[np.float64]
    last_outcome: PickOutcome | None
    scene_colors: npt.NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 3), np.uint8))
    object_ids: Mapping[int, int] = field(default_factory=lambda: MappingProxyType({}))
    table_height: float = 0.0
    recording: Path | None = None
    pick_speed: float | None = None
    """Sim seconds per wall second a pick runs at, at most (None: as fast as the cell runs)."""

    def object_id(self, detection: Detection) -> int:
        """The persistent id (and so the colour) of a detection's object: its track id, or its
        proposal id when it has none."""
        pid = detection.proposal.proposal_id
        return self.object_ids.get(pid, pid)

    @property
    def selected_detection(self) -> Detection | None:
        index = self.selected_detection_index
        return None if index is None else self.detections[index]

    @property
    def selected_grasp(self) -> GraspCandidate | None:
        index = self.selected_grasp_index
        return None if index is None else self.grasps[index]

