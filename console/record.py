"""What a session writes to its recording: one method per operator step.

The session calls these whether or not it records: a session without a recording (``--no-record``,
tests) has a :class:`SessionRecord` over no recorder, and every method does nothing. The entity
paths and the file's format are :mod:`recordings`'; this module decides what of the session's state
each step records.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import numpy.typing as npt

from console.snapshot import EpisodeRecord, MotionPreview
from core.camera_pose import CameraPose
from core.cell import ExecutionStep, PickOutcome, StepCallback
from core.detection import DetectionResult, QueryParse
from core.frames import RGBDFrame
from core.grasp import GraspCandidate
from pipeline.motion import MotionCheck
from recordings import SessionRecorder


class SessionRecord:
    """The session's recording, or nothing (``recorder`` None)."""

    def __init__(self, recorder: SessionRecorder | None) -> None:
        self.recorder = recorder

    @property
    def path(self) -> Path | None:
        return self.recorder.path if self.recorder is not None else None

    @property
    def step(self) -> int | None:
        """The recording's current ``step`` (None without a recording): where a replay finds it."""
        return self.recorder.step if self.recorder is not None else None

    def event(self, text: str, level: str = "INFO") -> None:
        if self.recorder is not None:
            self.recorder.log_event(text, level=level)

    def robot(self, description: Path, joint_names: tuple[str, ...], positions: npt.NDArray[np.float64]) -> None:
        if self.recorder is not None:
            self.recorder.log_robot(description, joint_names, positions)

    def robot_pose(self, joint_names: tuple[str, ...], positions: npt.NDArray[np.float64]) -> None:
        if self.recorder is not None:
            self.recorder.log_robot_pose(joint_names, positions)

    def frame(self, frame: RGBDFrame) -> None:
        if self.recorder is not None:
            self.recorder.log_frame(frame)

    def arm_silhouette(self, mask: npt.NDArray[np.bool_] | None) -> None:
        """The arm's silhouette on the frame recorded last (None: it is no longer shown)."""
        if self.recorder is not None:
            self.recorder.log_arm_silhouette(mask)

    def calibration(self, line: str, camera_pose: CameraPose | None) -> None:
        """The camera pose the session works with: the operator's line and, when calibrated, the file's
        document (residuals, date)."""
        if self.recorder is not None:
            self.recorder.log_calibration(line, None if camera_pose is None else camera_pose.to_dict())

    def query(self, text: str, parse: QueryParse | None) -> None:
        if self.recorder is not None:
            self.recorder.log_query(text, parse)

    def detections(self, result: DetectionResult, object_ids: dict[int, int]) -> None:
        if self.recorder is not None:
            self.recorder.log_detections(result, object_ids=object_ids)
            gains = result.white_balance_gains or (1.0, 1.0, 1.0)  # 1: the frame was encoded as it came
            self.recorder.log_scores({
                "top_detection": result.detections[0].score if result.detections else 0.0,
                **{f"white_balance_gain_{channel}": gain for channel, gain in zip("rgb", gains, strict=True)},
            })

    def grasps(self, grasps: list[GraspCandidate]) -> None:
        if self.recorder is not None:
            self.recorder.log_grasps(grasps)

    def chosen_grasp(self, grasp: GraspCandidate) -> None:
        """The grasp the operator (or the session, for them) selected or adjusted, with its score."""
        if self.recorder is not None:
            self.recorder.log_chosen_grasp(grasp)
            self.recorder.log_scores({"selected_grasp": grasp.score})

    def motion(self, check: MotionCheck, grasp_index: int, verdict: str) -> None:
        """A checked motion of the selected grasp: the whole plan and the twin's verdict."""
        if self.recorder is not None:
            self.recorder.log_motion(check.to_dict() | {"grasp_index": int(grasp_index)}, verdict, ok=check.ok)

    def with_planned_joints(self, on_step: StepCallback, preview: MotionPreview) -> StepCallback:
        """``on_step`` that first records the planned joints of ``preview`` on the sim clock from the
        pick's first step, so a replay shows the planned motion beside the executed one. Without a
        recording, or a preview without samples, ``on_step`` itself."""
        recorder = self.recorder
        if recorder is None or not preview.has_samples:
            return on_step
        logged = False

        def step(execution: ExecutionStep) -> None:
            nonlocal logged
            if not logged:
                logged = True
                recorder.log_planned_joints(
                    preview.joint_names, preview.times_s, preview.positions, start_sim_time_s=execution.sim_time_s
                )
            on_step(execution)

        return step

    def joint_state(self, names: list[str], positions: npt.NDArray[np.float64], sim_time_s: float,
                    gripper_width: float) -> None:
        if self.recorder is not None:
            self.recorder.log_joint_state(names, positions, sim_time_s, gripper_width)

    def live_image(self, rgb: npt.NDArray[np.uint8], sim_time_s: float, resolution: tuple[int, int] | None) -> None:
        if self.recorder is not None:
            self.recorder.log_live_image(rgb, sim_time_s, resolution)

    def episode(self, record: EpisodeRecord, grasp: GraspCandidate, outcome: PickOutcome) -> None:
        """An executed pick: the outcome, the episode's summary (what ``replay --summary`` reads) and
        the mark a replay finds a failure by."""
        if self.recorder is None:
            return
        self.recorder.log_outcome(outcome.to_dict() | {"query": record.query, "wall_seconds": record.wall_seconds})
        self.recorder.log_episode(
            {
                "episode": record.episode,
                "query": record.query,
                "object": record.object_label,
                "grasp": f"{grasp.approach} at [" + ", ".join(f"{v:.3f}" for v in grasp.position) + "]",
                "grasp_score": grasp.score,
                "adjusted": record.adjusted,
                "detect_ms": record.detect_ms,
                "plan_ms": record.plan_ms,
                "execute_wall_s": record.wall_seconds,
            }
            | outcome.to_dict()
        )
        self.recorder.log_pick_result(record.episode, outcome.success, f"outcome: {outcome.describe()}")

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
