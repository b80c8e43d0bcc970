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
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from console.events import BusyCommand, readonly
from core.cell import Box, FailureKind, Fixture, PickOutcome, WorkCell
from core.detection import Detection, QueryParse
from core.frames import CameraIntrinsics
from core.grasp import GraspCandidate, PickPhase

if TYPE_CHECKING:  # the snapshot reads a check's values only; importing the pipeline is the session's business
    from pipeline.motion import MotionCheck

PREVIEW_PERIOD_S = 0.05
"""A motion preview samples the planned motion this often: fine enough that scrubbing and playing
look smooth, few enough samples (about 20 a second of motion) to keep a snapshot light."""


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
    fixtures (the table and the tray as the cell's own boxes, so the 3D view draws the cell it is
    given, not a guess of it), its arm's URDF and joint names, the table's height. Read once per
    cell, so snapshots never ask it."""

    regions: Mapping[str, Box]
    robot_description: Path
    joint_names: tuple[str, ...]
    table_height: float
    fixtures: tuple[Fixture, ...] = ()

    @staticmethod
    def of(cell: WorkCell) -> CellDescription:
        return CellDescription(
            regions=MappingProxyType(dict(cell.named_regions())),
            robot_description=cell.robot_description(),
            joint_names=tuple(cell.joint_names()),
            table_height=float(cell.table_height),
            fixtures=tuple(cell.fixtures()),
        )


@dataclass(frozen=True)
class MotionPreview:
    """The planned and checked motion of the selected grasp, as the operator previews it.

    A sampled copy of a :class:`pipeline.motion.MotionCheck`, so that the GUI scrubs and plays it
    without knowing trajectories: times_s (N,) from the motion's start, positions (N, J) of
    joint_names, phases (N,) the pick phase of each sample, gripper_closed (N,) whether the fingers
    hold the object at that sample. ok / reason / kind / phase: the verdict (``kind`` and ``phase``
    say what a refusal is about). grasp_index: the grasp (an index into the snapshot's grasps) the
    motion was planned for. A refusal with no motion at all (nothing found) has no samples.
    Arrays are read-only.
    """

    grasp_index: int
    joint_names: tuple[str, ...]
    times_s: npt.NDArray[np.float64]
    positions: npt.NDArray[np.float64]
    phases: tuple[PickPhase, ...]
    gripper_closed: npt.NDArray[np.bool_]
    duration_s: float
    ok: bool
    reason: str
    kind: FailureKind | None = None
    phase: PickPhase | None = None
    grasp_width: float = 0.0
    """The finger opening at the grasp (m): what the fingers close to while they hold the object."""

    @staticmethod
    def of(check: MotionCheck, grasp_index: int, *, grasp_width: float = 0.0,
           period_s: float = PREVIEW_PERIOD_S) -> MotionPreview:
        """The preview of ``check`` (for grasp ``grasp_index``), sampled every ``period_s``."""
        motion = check.motion
        if motion is None or not motion.segments:
            return MotionPreview(
                grasp_index=int(grasp_index), joint_names=(), times_s=readonly(np.zeros(0)),
                positions=readonly(np.zeros((0, 0))), phases=(), gripper_closed=readonly(np.zeros(0, bool)),
                duration_s=0.0, ok=check.ok, reason=check.reason, kind=check.kind, phase=check.phase,
                grasp_width=float(grasp_width),
            )
        times, positions, segment_of = motion.timeline(period_s)
        segments = np.asarray(segment_of, dtype=np.int64)
        closed = (segments > motion.close_after) & (segments <= motion.open_after)
        return MotionPreview(
            grasp_index=int(grasp_index),
            joint_names=tuple(motion.joint_names),
            times_s=readonly(np.asarray(times, dtype=np.float64)),
            positions=readonly(np.asarray(positions, dtype=np.float64)),
            phases=tuple(motion.segments[i].phase for i in segment_of),
            gripper_closed=readonly(closed),
            duration_s=float(motion.duration_s),
            ok=check.ok,
            reason=check.reason,
            kind=check.kind,
            phase=check.phase,
            grasp_width=float(grasp_width),
        )

    @property
    def has_samples(self) -> bool:
        return len(self.times_s) > 0

    @property
    def verdict(self) -> str:
        """The verdict in one line, as the status line and the Motion panel say it: the pipeline's
        own words ("Motion planned and checked: 4.1 s, clear", "Motion refused: the forearm would
        hit the tray wall during the carry")."""
        if self.ok:
            return f"Motion {self.reason}" if self.reason else f"Motion planned: {self.duration_s:.1f} s"
        return f"Motion refused: {self.reason}"

    @property
    def focus_time_s(self) -> float:
        """Where a preview is first shown: for a refused motion, the middle of the phase the refusal
        is about (where it goes wrong); otherwise the moment the fingers close (where the gripper
        must fit). 0 when neither is known."""
        if not self.has_samples:
            return 0.0
        if not self.ok and self.phase is not None:
            inside = [i for i, p in enumerate(self.phases) if p == self.phase]
            if inside:
                return float((self.times_s[inside[0]] + self.times_s[inside[-1]]) / 2.0)
        closed = np.flatnonzero(self.gripper_closed)
        if not len(closed):
            return 0.0
        # A hair before the first sample that holds: the grasp pose with the fingers still open.
        return max(0.0, float(self.times_s[closed[0]]) - 1e-6)

    def index_at(self, time_s: float) -> int:
        """The last sample at or before ``time_s`` (clamped to the motion)."""
        if not self.has_samples:
            raise ValueError("this motion preview has no samples (no motion was found)")
        k = int(np.searchsorted(self.times_s, float(time_s), side="right")) - 1
        return min(max(k, 0), len(self.times_s) - 1)

    def positions_at(self, time_s: float) -> npt.NDArray[np.float64]:
        """The planned joints at ``time_s`` (clamped), linear between the samples: what a scrubbed
        or played preview shows."""
        k = self.index_at(time_s)
        if k + 1 >= len(self.times_s):
            return np.array(self.positions[k], dtype=np.float64)
        t0, t1 = float(self.times_s[k]), float(self.times_s[k + 1])
        s = 0.0 if t1 <= t0 else min(max((float(time_s) - t0) / (t1 - t0), 0.0), 1.0)
        return (1.0 - s) * self.positions[k] + s * self.positions[k + 1]

    def phase_at(self, time_s: float) -> PickPhase:
        return self.phases[self.index_at(time_s)]

    def closed_at(self, time_s: float) -> bool:
        return bool(self.gripper_closed[self.index_at(time_s)])


@dataclass(frozen=True)
class CameraView:
    """The last camera frame as the GUI shows it (read-only arrays). live: a frame taken while the
    arm moves (the detections' masks no longer fit it); sim_time_s: when it was taken."""

    rgb: npt.NDArray[np.uint8]
    intrinsics: CameraIntrinsics
    cam_to_world: npt.NDArray[np.float64]
    live: bool = False
    sim_time_s: float = 0.0


NOT_CALIBRATED = "camera pose: the cell's own (not calibrated)"
"""The View panel's calibration line when the session was given no camera-pose file."""


SILHOUETTE_FITS = 0.9
"""The share of the silhouette on the arm from which the operator is told it fits: a right pose puts
nearly all of it there (edges and depth noise take a few percent), a pose a few centimetres or degrees
off leaves a large part on the table behind."""


@dataclass(frozen=True)
class ArmSilhouetteView:
    """The arm's silhouette on the still camera frame, as the GUI draws it: mask (H, W bool, read-only)
    at the joints the frame was taken at, through the pose it carries. on_arm: the share of the
    silhouette where the camera's depth agrees with the arm's model (None when the frame has no
    depth there): the fit in one number, for the operator. render_ms: how long it took to draw."""

    mask: npt.NDArray[np.bool_]
    on_arm: float | None
    render_ms: float

    def describe(self) -> str:
        """One line for the operator ("the silhouette fits: 97% on the arm")."""
        if not np.any(self.mask):
            return "Arm silhouette: the arm is out of the camera's view."
        if self.on_arm is None:
            return "Arm silhouette shown (the camera gave no depth on it to check the fit)."
        verdict = "fits" if self.on_arm >= SILHOUETTE_FITS else "does not fit"
        return f"The silhouette {verdict}: {100.0 * self.on_arm:.0f}% on the arm (by the camera's depth)."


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
    fixtures: the cell's table and tray as boxes (empty when the cell does not know them).
    motion: the preview of the selected grasp's planned and checked motion (None before it is
    planned, or with no valid grasp selected); motion_planning: one is being planned.
    show_arm_silhouette / arm_silhouette / calibration: the calibration check (the View panel).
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
    fixtures: tuple[Fixture, ...] = ()
    motion: MotionPreview | None = None
    motion_planning: bool = False
    show_arm_silhouette: bool = False
    """The operator asked for the arm's silhouette over the camera image (View > Arm silhouette)."""
    arm_silhouette: ArmSilhouetteView | None = None
    """The silhouette on the still frame (None while it is off, or not drawn on this frame yet)."""
    calibration: str = NOT_CALIBRATED
    """The camera pose the session works with, in one line: the calibration's summary, or NOT_CALIBRATED."""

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

