"""The headless console session: the state machine that the GUI binds to and the tests drive.

scene -> query -> detections -> (select detection) -> grasp candidates -> (select grasp) -> execute
-> outcome. Every step is recorded. Nothing here imports viser: the GUI is a thin layer that calls
these methods from worker threads and redraws on the events the session publishes.

Rules:
- Commands that change state are refused while a long command (detect, execute) is running, with a
  message, never raced.
- A failed step leaves the session as it was before that step (a bad query keeps the last
  detections; a refused grasp keeps the selection), and the session keeps working.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path

import numpy as np

from core.cell import ExecutionStep, PickOutcome, TargetError, WorkCell
from core.detection import Detection, DetectionResult
from core.frames import RGBDFrame
from core.grasp import GraspCandidate, PickPhase, PickPlan
from manipulation import PlanError
from perception import Detector, QueryError, make_encoder, parse_query
from pipeline import GraspSet, PickPipeline
from recordings import SessionRecorder
from sim import SceneSpec, SimWorld

from ._defaults import DEFAULT_MODEL
from ._memory import release_free_memory


HISTORY_LENGTH = 20
BUSY_MESSAGES = {
    "detect": "Detecting...",
    "execute": "Executing: planning the pick...",
    "new scene": "Building the scene...",
}


class SessionError(RuntimeError):
    """A command the operator gave cannot be carried out; the message says why, in plain words."""


@dataclass
class SessionConfig:
    """What a session starts with. The defaults are the embedded ones the README promises."""

    seed: int = 0
    num_objects: int = 6
    model: str = DEFAULT_MODEL
    threshold: float | None = None
    record_path: Path | None = None
    record: bool = True
    graspable_only: bool = False


@dataclass(frozen=True)
class SessionEvent:
    """Published to subscribers (the GUI) after each change. kind names what changed."""

    kind: str
    message: str = ""
    payload: dict[str, object] = field(default_factory=dict)


@dataclass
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


def outcome_to_dict(outcome: PickOutcome) -> dict[str, object]:
    return {
        "success": bool(outcome.success),
        "grasped": bool(outcome.grasped),
        "held_after_carry": bool(outcome.held_after_carry),
        "in_tray": bool(outcome.in_tray),
        "failed_phase": outcome.failed_phase,
        "failure": outcome.failure,
        "reason": outcome.reason,
        "phases_completed": list(outcome.phases_completed),
        "sim_seconds": float(outcome.sim_seconds),
        "object_final_position": [float(v) for v in outcome.object_final_position],
    }


def describe_outcome(outcome: PickOutcome) -> str:
    if outcome.success:
        return f"Pick succeeded: object lifted, carried and placed in the tray ({outcome.sim_seconds:.1f} s sim)."
    phase = outcome.failed_phase or "unknown phase"
    return f"Pick failed during {phase}: {outcome.reason}"


def default_record_path() -> Path:
    return Path("runs") / f"session-{datetime.now().strftime('%Y%m%d-%H%M%S')}.rrd"


class Session:
    """One operator session over one simulated work cell.

    Thread-safe: any method may be called from any thread. Long commands hold the 'busy' slot so
    that a second long command (two Executes, Detect during Execute) is refused with a message.
    """

    def __init__(
        self,
        config: SessionConfig | None = None,
        *,
        cell: WorkCell | None = None,
        detector: Detector | None = None,
        recorder: SessionRecorder | None = None,
        cell_factory: Callable[[int], WorkCell] | None = None,
    ) -> None:
        """cell: the work cell to start on (default: ``cell_factory(config.seed)``). cell_factory:
        builds the cell for a scene seed (New scene, Reset); default: a seeded ``sim.SimWorld``."""
        self.config = config or SessionConfig()
        self._lock = threading.RLock()
        self._busy: str | None = None
        self._subscribers: list[Callable[[SessionEvent], None]] = []
        self._stop = threading.Event()

        self._cell_factory = cell_factory or self._sim_cell
        self.cell: WorkCell = cell if cell is not None else self._cell_factory(self.config.seed)
        if detector is None:
            encoder = make_encoder(self.config.model)
            detector = Detector(encoder) if self.config.threshold is None else Detector(
                encoder, threshold=self.config.threshold
            )
        self.detector = detector
        self.pipeline = PickPipeline(self.cell, detector)
        if recorder is None and self.config.record:
            path = self.config.record_path or default_record_path()
            path.parent.mkdir(parents=True, exist_ok=True)
            recorder = SessionRecorder(path)
        self.recorder = recorder
        if self.recorder is not None:
            self.recorder.send_blueprint()

        self.seed = self.config.seed
        self.frame: RGBDFrame | None = None
        self.result: DetectionResult | None = None
        self.selected_detection: Detection | None = None
        self.grasps: list[GraspCandidate] = []
        self.selected_grasp: GraspCandidate | None = None
        self.selected_grasp_index: int | None = None
        self.grasp_adjusted = False
        self.query_history: list[str] = []
        self._grasp_set: GraspSet | None = None
        self.last_outcome: PickOutcome | None = None
        self.episodes: list[EpisodeRecord] = []
        self.phase: PickPhase | None = None
        self._scene_cloud: tuple[np.ndarray, np.ndarray] | None = None
        self.status = "Ready. Type what to pick and press Detect."
        self._capture()

    # ------------------------------------------------------------------ events
    def subscribe(self, callback: Callable[[SessionEvent], None]) -> Callable[[], None]:
        """Register a listener; returns a function that unsubscribes it."""
        with self._lock:
            self._subscribers.append(callback)

        def unsubscribe() -> None:
            with self._lock:
                if callback in self._subscribers:
                    self._subscribers.remove(callback)

        return unsubscribe

    def _publish(self, kind: str, message: str = "", **payload: object) -> None:
        if message:
            self.status = message
        event = SessionEvent(kind, message, dict(payload))
        for callback in list(self._subscribers):
            callback(event)

    def _fail(self, message: str) -> SessionError:
        self.status = message
        self._log_event(f"refused: {message}")
        self._publish("error", message)
        return SessionError(message)

    def _log_event(self, text: str) -> None:
        if self.recorder is not None:
            self.recorder.log_event(text)

    @contextmanager
    def _long_command(self, name: str) -> Iterator[None]:
        with self._lock:
            if self._busy is not None:
                raise self._fail(f"Busy: {self._busy} is running. Wait for it to finish (or press Stop).")
            self._busy = name
        self._publish("busy", BUSY_MESSAGES.get(name, f"{name.capitalize()}..."), busy=name)
        try:
            yield
        finally:
            with self._lock:
                self._busy = None
            release_free_memory()
            self._publish("idle", busy=None)

    @property
    def busy(self) -> str | None:
        return self._busy

    # ------------------------------------------------------------------ scene
    def _sim_cell(self, seed: int) -> WorkCell:
        spec = SceneSpec(seed=seed, num_objects=self.config.num_objects, graspable_only=self.config.graspable_only)
        return SimWorld(spec)

    def scene_cloud(self) -> tuple[np.ndarray, np.ndarray]:
        """The scene point cloud and its per-point segment ids (-1: table/background) for display."""
        with self._lock:
            if self.result is not None:
                return self.result.scene_points, self.result.scene_segment
            if self._scene_cloud is None and self.frame is not None:
                proposal_set = self.pipeline.propose(self.frame)
                self._scene_cloud = (proposal_set.scene_points, proposal_set.scene_segment)
            if self._scene_cloud is None:
                return np.zeros((0, 3)), np.zeros(0, np.int32)
            return self._scene_cloud

    def _capture(self) -> RGBDFrame:
        frame = self.pipeline.observe()
        self.frame = frame
        self._scene_cloud = None
        if self.recorder is not None:
            self.recorder.log_frame(frame)
        return frame

    def _clear_selection(self) -> None:
        self.result = None
        self.selected_detection = None
        self.grasps = []
        self.selected_grasp = None
        self.selected_grasp_index = None
        self.grasp_adjusted = False
        self._grasp_set = None

    def new_scene(self, seed: int | None = None) -> None:
        """Replace the work cell with a freshly seeded one (a random seed when None)."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**31 - 1))
        if seed < 0:
            raise self._fail(f"Seed must be a non-negative integer, got {seed}.")
        with self._long_command("new scene"):
            # Close first: only one live sim world per process gets the (faster) EGL renderer.
            self.cell.close()
            try:
                self._set_cell(self._cell_factory(seed))
            except Exception as exc:
                self._set_cell(self._cell_factory(self.seed))
                raise self._fail(f"Could not build scene {seed}: {exc}; kept seed {self.seed}.") from None
            self.seed = seed
            with self._lock:
                self._clear_selection()
            self._log_event(f"new scene seed={seed}")
            self._capture()
        self._publish("scene", f"New scene (seed {seed}).", seed=seed)

    def _set_cell(self, cell: WorkCell) -> None:
        self.cell = cell
        self.pipeline = PickPipeline(cell, self.detector)

    def reset(self) -> None:
        """Rebuild the current scene as it was at the start (same seed)."""
        self.new_scene(self.seed)

    # ------------------------------------------------------------------ detect
    @property
    def threshold(self) -> float:
        return self.detector.threshold

    def set_threshold(self, value: float) -> None:
        """Set the detection score threshold (calibrated score in [0, 1]); applies from the next Detect."""
        if not np.isfinite(value) or not 0.0 <= value <= 1.0:
            raise self._fail(f"Threshold must be between 0 and 1, got {value}.")
        self.detector.threshold = float(value)
        self._log_event(f"threshold {value:.2f}")
        self._publish("status", f"Threshold set to {value:.2f}; press Detect to apply.")

    def detect(self, query: str) -> DetectionResult:
        """Find the objects that match a plain-words query in a fresh camera frame.

        Several queries at once are separated by ';' ("red cube; blue ball"): the frame's proposals
        and crop embeddings are computed once and the detections of all queries are merged.
        """
        try:
            queries = self.pipeline.parse_queries(query)
        except QueryError as exc:
            raise self._fail(str(exc)) from None
        with self._long_command("detect"):
            frame = self._capture()
            if self.recorder is not None:
                self.recorder.log_query(query, parse_query(queries[0]) if len(queries) == 1 else None)
            self._log_event(f"detect query={query!r}")
            try:
                result = self.pipeline.detect(frame, query)
            except QueryError as exc:
                raise self._fail(str(exc)) from None
            with self._lock:
                self._clear_selection()
                self.result = result
                self._remember(query)
            if self.recorder is not None:
                self.recorder.log_detections(result)
                self.recorder.log_scores(
                    {"top_detection": result.detections[0].score if result.detections else 0.0}
                )
        if not result.detections:
            best = max((d.score for d in result.all_scores), default=0.0)
            if not result.proposals:
                message = "No objects found on the table."
            else:
                message = (
                    f"Nothing matches '{result.parse.target_phrase}': best score {best:.2f} is below "
                    f"the threshold {result.threshold:.2f} ({len(result.proposals)} objects seen)."
                )
            self._publish("detections", message)
            return result
        self._publish(
            "detections",
            f"{len(result.detections)} detection(s) for '{result.parse.target_phrase}' "
            f"({result.timings_ms.get('total', 0.0):.0f} ms).",
        )
        self.select_detection(0)
        return result

    def _remember(self, query: str) -> None:
        if query in self.query_history:
            self.query_history.remove(query)
        self.query_history.insert(0, query)
        del self.query_history[HISTORY_LENGTH:]

    def detection_at_pixel(self, u: float, v: float) -> int | None:
        """Index of the detection whose mask covers image pixel (u, v) (column, row), else None."""
        result = self.result
        if result is None:
            return None
        col, row = int(round(u)), int(round(v))
        for index, detection in enumerate(result.detections):
            mask = detection.proposal.mask
            if 0 <= row < mask.shape[0] and 0 <= col < mask.shape[1] and mask[row, col]:
                return index
        return None

    def select_detection_at_pixel(self, u: float, v: float) -> list[GraspCandidate]:
        """Select the detection under an image click (the operator clicked on the camera image)."""
        index = self.detection_at_pixel(u, v)
        if index is None:
            raise self._fail(f"No detection at pixel ({u:.0f}, {v:.0f}): click inside a highlighted object.")
        return self.select_detection(index)

    def select_detection(self, index: int) -> list[GraspCandidate]:
        """Choose one of the current detections and plan grasp candidates for it."""
        with self._lock:
            if self._busy == "execute":
                raise self._fail("Busy: execute is running; selection is locked until it ends.")
            if self.result is None or not self.result.detections:
                raise self._fail("No detections to select from: run Detect first.")
            if not 0 <= index < len(self.result.detections):
                raise self._fail(f"Detection {index} does not exist (there are {len(self.result.detections)}).")
            detection = self.result.detections[index]
            result = self.result
            frame = self.frame
        if frame is None:
            raise self._fail("No camera frame yet: press Detect first.")
        target_id = detection.proposal.proposal_id
        grasp_set = self.pipeline.plan(frame, self.pipeline.target_from_detection(frame, result, detection))
        grasps = list(grasp_set.candidates)
        plan_ms = grasp_set.plan_ms
        with self._lock:
            self.selected_detection = detection
            self.grasps = grasps
            self.selected_grasp = None
            self.selected_grasp_index = None
            self.grasp_adjusted = False
            self._grasp_set = grasp_set
        if self.recorder is not None:
            self.recorder.log_grasps(grasps)
        self._log_event(f"select detection {index} (proposal {target_id}, score {detection.score:.2f})")
        valid = sum(g.valid for g in grasps)
        if valid:
            message = f"Detection {index} selected: {valid} of {len(grasps)} grasps valid ({plan_ms:.0f} ms). Select a grasp."
        else:
            reason = grasps[0].refusal if grasps else "no candidates could be generated"
            message = f"Detection {index} selected, but no grasp is valid: {reason}"
        self._publish("grasps", message, detection=index)
        return grasps

    def select_grasp(self, index: int) -> GraspCandidate:
        with self._lock:
            if self._busy == "execute":
                raise self._fail("Busy: execute is running; selection is locked until it ends.")
            if not self.grasps:
                raise self._fail("No grasp candidates: detect an object and select it first.")
            if not 0 <= index < len(self.grasps):
                raise self._fail(f"Grasp {index} does not exist (there are {len(self.grasps)}).")
            grasp = self.grasps[index]
            self.selected_grasp = grasp
            self.selected_grasp_index = index
            self.grasp_adjusted = False
        if self.recorder is not None:
            self.recorder.log_chosen_grasp(grasp)
            self.recorder.log_scores({"selected_grasp": grasp.score})
        self._log_event(f"select grasp {index}: {grasp.summary()}")
        if grasp.valid:
            message = f"Grasp {index} selected (score {grasp.score:.2f}). Press Execute."
        else:
            message = f"Grasp {index} selected but refused: {grasp.refusal}"
        self._publish("selection", message, grasp=index)
        return grasp

    def adjust_grasp(self, pose: np.ndarray, *, log: bool = True) -> GraspCandidate:
        """Re-check and re-score an operator-adjusted pose of the selected grasp (the gizmo).

        The adjusted grasp replaces the selection; it may be refused (with the reason), in which case
        Execute refuses it until it is moved back to a valid pose. ``log=False`` skips the recording
        while dragging; the GUI logs the final pose when the drag ends.
        """
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise self._fail("The adjusted grasp pose is not a finite 4x4 transform.")
        with self._lock:
            if self._busy == "execute":
                raise self._fail("Busy: execute is running; the grasp cannot be adjusted now.")
            if self.selected_grasp is None or self._grasp_set is None or self.selected_grasp_index is None:
                raise self._fail("Select a grasp before adjusting it.")
            grasp_set = self._grasp_set
            before = self.selected_grasp
            index = self.selected_grasp_index
        adjusted = self.pipeline.rescore(grasp_set, pose, object_id=before.object_id)
        with self._lock:
            if self.selected_grasp_index != index:
                raise self._fail("The selection changed while the grasp was being re-scored.")
            self.grasps[index] = adjusted
            self.selected_grasp = adjusted
            self.grasp_adjusted = True
        if log:
            self.log_adjustment(before.pose, adjusted)
        state = f"valid, score {adjusted.score:.2f}" if adjusted.valid else f"refused: {adjusted.refusal}"
        self._publish("adjusted", f"Adjusted grasp {index}: {state}.", grasp=index, valid=adjusted.valid)
        return adjusted

    def log_adjustment(self, from_pose: np.ndarray, to: GraspCandidate) -> None:
        """Record an operator adjustment (from pose -> to pose, with the new verdict)."""
        def where(pose: np.ndarray) -> str:
            return "[" + ", ".join(f"{v:.3f}" for v in pose[:3, 3]) + "]"

        verdict = f"score {to.score:.2f}" if to.valid else f"refused: {to.refusal}"
        self._log_event(f"adjust grasp {self.selected_grasp_index} from {where(from_pose)} to {where(to.pose)} ({verdict})")
        if self.recorder is not None:
            self.recorder.log_chosen_grasp(to)
            self.recorder.log_scores({"selected_grasp": to.score})

    # ------------------------------------------------------------------ execute
    def stop(self) -> None:
        """Ask a running execution to stop at the next control step."""
        if self._busy == "execute":
            self._stop.set()
            self._log_event("stop requested")
            self._publish("status", "Stopping...")

    def execute(self) -> PickOutcome:
        """Run the pick/place plan for the selected grasp; the outcome comes from physics."""
        with self._lock:
            grasp = self.selected_grasp
            detection = self.selected_detection
            grasp_set = self._grasp_set
            query = self.result.parse.text if self.result is not None else ""
        if grasp is None or detection is None or grasp_set is None:
            raise self._fail("Nothing selected: detect an object and select a grasp before Execute.")
        if not grasp.valid:
            raise self._fail(f"Grasp refused: {grasp.refusal}")
        try:
            plan: PickPlan = self.pipeline.make_plan(grasp)
        except PlanError as exc:
            raise self._fail(f"Cannot plan this pick: {exc}") from None
        with self._long_command("execute"):
            self._stop.clear()
            self._log_event(f"execute grasp on proposal {detection.proposal.proposal_id}")
            started = time.perf_counter()
            try:
                outcome = self.pipeline.execute(
                    plan,
                    grasp_set.target,
                    on_step=self._on_execution_step,
                    on_phase=self._on_phase,
                    stop=self._stop,
                )
            except TargetError as exc:
                raise self._fail(f"Cannot execute: {exc}.") from None
            wall = time.perf_counter() - started
            label = f"proposal {detection.proposal.proposal_id}"
            if outcome.target_label:
                label += f" ({outcome.target_label})"
            with self._lock:
                detect_ms = self.result.timings_ms.get("total", 0.0) if self.result is not None else 0.0
                record = EpisodeRecord(
                    episode=len(self.episodes),
                    query=query,
                    object_proposal_id=detection.proposal.proposal_id,
                    grasp_summary=grasp.summary(),
                    outcome=outcome,
                    wall_seconds=wall,
                    object_label=label,
                    grasp_score=grasp.score,
                    adjusted=self.grasp_adjusted,
                    detect_ms=detect_ms,
                    plan_ms=grasp_set.plan_ms,
                )
                self.last_outcome = outcome
                self.phase = None
                self.episodes.append(record)
                self._clear_selection()
            if self.recorder is not None:
                payload = outcome_to_dict(outcome) | {"query": query, "wall_seconds": wall}
                self.recorder.log_outcome(payload)
                self.recorder.log_episode(
                    {
                        "episode": record.episode,
                        "query": query,
                        "object": label,
                        "grasp": f"{grasp.approach} at [" + ", ".join(f"{v:.3f}" for v in grasp.position) + "]",
                        "grasp_score": grasp.score,
                        "adjusted": record.adjusted,
                        "detect_ms": detect_ms,
                        "plan_ms": record.plan_ms,
                        "execute_wall_s": wall,
                    }
                    | outcome_to_dict(outcome)
                )
            self._log_event(f"outcome: {describe_outcome(outcome)}")
            self._capture()
        self._publish("outcome", describe_outcome(outcome), success=outcome.success)
        return outcome

    def _on_phase(self, phase: PickPhase) -> None:
        self.phase = phase
        self._log_event(f"phase {phase}")
        self._publish("phase", f"Executing: {phase}...", phase=phase)

    def _on_execution_step(self, step: ExecutionStep) -> None:
        if self.recorder is not None:
            self.recorder.log_joint_state(step.joint_names, step.joint_positions, step.sim_time_s, step.gripper_width)
        self._publish("joints", phase=step.phase, positions=step.joint_positions)

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.cell.close()
