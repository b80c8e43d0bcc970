"""A read-only picture of the session at one moment: what the GUI draws from.

``Session.snapshot()`` builds one under the session's lock. Its containers are tuples and
read-only mappings, its arrays read-only views, and the session never mutates the values it holds
(it replaces them), so a snapshot stays the same however long a drawing thread keeps it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from console.events import BusyCommand
from core.cell import Box, PickOutcome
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


@dataclass(frozen=True)
class CameraView:
    """The last camera frame as the GUI shows it (read-only arrays)."""

    rgb: npt.NDArray[np.uint8]
    intrinsics: CameraIntrinsics
    cam_to_world: npt.NDArray[np.float64]


@dataclass(frozen=True)
class SessionSnapshot:
    """Everything the console shows, at one moment.

    status: the status line (owned by the session); status_is_error: it says why something was
    refused or failed. busy: the long command running, if any.
    detections / grasps: the current lists, with the selection as indices into them (None: nothing
    selected). scene_points / scene_segments: the scene cloud and each point's segment (object) id,
    -1 for the table and background. regions: the cell's named regions (e.g. "tray") as world boxes.
    robot_description: the arm's URDF. joint_positions: the arm's last known joints.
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

    @property
    def selected_detection(self) -> Detection | None:
        index = self.selected_detection_index
        return None if index is None else self.detections[index]

    @property
    def selected_grasp(self) -> GraspCandidate | None:
        index = self.selected_grasp_index
        return None if index is None else self.grasps[index]

