"""The headless console session: the state machine that the GUI binds to and the tests drive.

scene -> query -> detections -> (select detection) -> grasp candidates -> (select grasp) -> execute
-> outcome. Every step is recorded. Nothing here imports viser: the GUI is a thin layer that calls
these methods from worker threads, redraws from :meth:`Session.snapshot` on the typed events the
session publishes (:mod:`console.events`), and never touches the work cell itself.

Rules:
- Commands that change state are refused while a long command (detect, execute) is running, with a
  message, never raced.
- A failed step leaves the session as it was before that step (a bad query keeps the last
  detections; a refused grasp keeps the selection), and the session keeps working.
- The selected grasp's whole motion is planned and checked (``PickPipeline.plan_motion``) as soon as
  the grasp is selected, on a worker of the session's own, so the operator sees the verdict (and the
  GUI its ghost arm) before anything moves; a newer selection supersedes it and Stop discards it.
  Execute runs exactly that checked motion, and refuses a motion the check refused.
- The arm's silhouette (the operator's calibration check, :mod:`pipeline.silhouette`) is drawn on the
  still frame at the joints the frame was taken at, through the pose the frame carries (what
  perception uses), never on live frames: it is drawn on the thread that asks for it or takes the
  frame (a worker, never the GUI's), and a silhouette drawn for a frame that was replaced meanwhile
  is dropped. Drawing it can fail (a URDF the renderer cannot load): that is said, and the session
  goes on without it.
- A camera pose given to the session (``camera_pose``, a calibration's answer) is given to every cell
  the session builds (``core.camera_pose.apply_camera_pose``: the frames carry it), shown and recorded.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType

import numpy as np
import numpy.typing as npt

from access import MAX_PIXEL, with_actor
from console._memory import release_free_memory
from console.declutter import DEFAULT_MAX_ATTEMPTS, DeclutterReport, clear_table
from console.errors import SessionError
from console.events import (
    Busy,
    BusyCommand,
    DetectionsFound,
    GraspAdjusted,
    GraspSelected,
    GraspsPlanned,
    Idle,
    MotionChecked,
    OverlayChanged,
    PickFinished,
    Refused,
    SceneChanged,
    SessionEvent,
    StatusChanged,
    Subscribers,
    ThresholdChanged,
    readonly,
)
from console.guards import (
    index_problem,
    number_problem,
    rigid_transform_problem,
    seed_problem,
    text_problem,
)
from console.record import SessionRecord
from console.snapshot import (
    NOT_CALIBRATED,
    ArmSilhouetteView,
    CameraView,
    CellDescription,
    EpisodeRecord,
    MotionPreview,
    SessionSnapshot,
)
from console.tracking import ObjectTracker
from console.watching import LiveFeed, PickPacer, PickWatcher
from core.camera_pose import CameraPose, apply_camera_pose
from core.cell import CellStatus, CellUnavailable, ExecutionStep, PickOutcome, ReportsHealth, TargetError, WorkCell
from core.detection import Detection, DetectionResult
from core.frames import RGBDFrame
from core.grasp import GraspCandidate, PickPhase, PickPlan
from core.trajectory import DEFAULT_SPEED_SCALE
from manipulation import PlanError
from manipulation.motion import MotionConfig
from perception import Detector, QueryError, make_encoder, parse_query
from pipeline import GraspSet, PickPipeline
from pipeline.declutter import DEFAULT_MAX_CONSECUTIVE_FAILURES
from pipeline.motion import MotionCheck
from pipeline.silhouette import ArmSilhouette, depth_agreement
from recordings import SessionRecorder
from recordings.recovery import default_record_path
from sim import SceneSpec, SimWorld

__all__ = [
    "BUSY_MESSAGES",
    "HISTORY_LENGTH",
    "MOTION_WAIT_S",
    "EpisodeRecord",
    "MotionPreview",
    "Session",
    "SessionConfig",
    "SessionError",
    "SessionEvent",
    "SessionSnapshot",
]

HISTORY_LENGTH = 20
BUSY_MESSAGES: dict[BusyCommand, str] = {
    "detect": "Detecting...",
    "execute": "Executing: planning the pick...",
    "new scene": "Building the scene...",
}
MOTION_WAIT_S = 30.0
"""Execute waits at most this long for the selected grasp's motion preview still being planned, and
runs that checked motion, rather than planning the same motion a second time."""
HEALTH_PERIOD_S = 1.0
"""How often a cell in another process (``core.cell.ReportsHealth``) is asked whether it is there."""


@dataclass(frozen=True)
class _MotionRequest:
    """One motion preview to plan: for ``grasp`` (index ``grasp_index`` of ``grasp_set``), valid only
    while the session's motion generation is still ``generation`` and Stop was not pressed since
    ``stop_generation``."""

    generation: int
    stop_generation: int
    grasp_index: int
    grasp: GraspCandidate
    grasp_set: GraspSet
    pipeline: PickPipeline
    context: str = ""
    """What the status line said of the selection: the verdict's message starts with it."""


@dataclass(frozen=True)
class _CheckedMotion:
    """A planned and checked motion with what it was planned for: the plan Execute then runs (the
    very plan the check was made on) and the grasp it belongs to."""

    check: MotionCheck
    plan: PickPlan
    grasp: GraspCandidate
    preview: MotionPreview


@dataclass
class SessionConfig:
    """What a session starts with. The defaults are the embedded ones the README promises."""

    seed: int = 0
    num_objects: int = 6
    model: str | None = None
    """The detector backend (a ``perception.make_encoder`` spec); None: the default, shipped one."""
    threshold: float | None = None
    white_balance: bool = True
    """Correct the camera's exposure and colour cast from the table before encoding
    (``perception.white_balance``); off for a table whose colour is not the one the model was trained on."""
    record_path: Path | None = None
    record: bool = True
    graspable_only: bool = False
    live_camera_hz: float = 7.0
    """Live camera frames per wall second while the arm moves (0: none; :class:`console.watching.LiveFeed`)."""
    live_camera_scale: float = 0.5
    """Their resolution relative to the camera's, where the cell renders a cheaper picture
    (:class:`core.cell.PreviewCamera`): the page shows them at about half size, and a render's cost
    follows its pixel count."""
    pick_speed: float | None = None
    """At most this many sim seconds per wall second while the arm moves, so that a pick can be
    watched (:class:`console.watching.PickPacer`); None: as fast as the cell runs."""
    speed_scale: float = DEFAULT_SPEED_SCALE
    """The arm's planned speed: the share of its joint velocity limits (and, squared, its
    acceleration limits) its trajectories are timed for (``manipulation.motion.MotionConfig``)."""


class Session:
    """One operator session over one work cell.

    Thread-safe: any method may be called from any thread. Long commands hold the 'busy' slot so
    that a second long command (two Executes, Detect during Execute) is refused with a message.
    The status line is the session's own: it changes with the events it publishes, and readers
    (the GUI) take it from :meth:`snapshot`.
    """

    def __init__(
        self,
        config: SessionConfig | None = None,
        *,
        cell: WorkCell | None = None,
        detector: Detector | None = None,
        recorder: SessionRecorder | None = None,
        cell_factory: Callable[[int], WorkCell] | None = None,
        camera_pose: CameraPose | None = None,
    ) -> None:
        """cell: the work cell to start on (default: ``cell_factory(config.seed)``). cell_factory:
        builds the cell for a scene seed (New scene, Reset); default: a seeded ``sim.SimWorld``.
        camera_pose: a calibration's answer (``--camera-pose FILE``), given to every cell the session
        uses, so perception places points where the calibration says the camera is; shown in the View
        panel and recorded. None: the cell's own pose, not calibrated."""
        self.camera_pose = camera_pose
        self.config = config or SessionConfig()
        self._lock = threading.RLock()
        self._busy: BusyCommand | None = None
        self._subscribers = Subscribers()
        self._stop = threading.Event()
        self._stop_generation = 0  # Stop bumps it: a detect or plan that started before is discarded
        self._planning = 0  # grasp plans running (outside the busy slot)
        # The selected grasp's motion preview: planned on a worker of its own, newest selection first.
        # Every change of the selected grasp bumps the generation; a result for an older one is dropped.
        self._motion_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="motion-preview")
        self._motion_future: Future[None] | None = None
        self._motion_generation = 0
        self._motion: _CheckedMotion | None = None
        self._motion_target: GraspCandidate | None = None
        """The grasp the current motion generation is (being) planned for; None: no preview asked."""

        self._cell_factory = self._posed(cell_factory or self._sim_cell)
        self.cell: WorkCell = cell if cell is not None else self._cell_factory(self.config.seed)
        if cell is not None and camera_pose is not None:
            apply_camera_pose(cell, camera_pose)
        if detector is None:
            encoder = make_encoder(self.config.model)
            detector = Detector(encoder, threshold=self.config.threshold, white_balance=self.config.white_balance)
        self.detector = detector
        self.pipeline = PickPipeline(self.cell, detector, motion=MotionConfig(speed_scale=self.config.speed_scale))
        if recorder is None and self.config.record:
            path = self.config.record_path or default_record_path()
            path.parent.mkdir(parents=True, exist_ok=True)
            recorder = SessionRecorder(path)
        self.recorder = recorder
        if recorder is not None:
            recorder.send_blueprint()
            recorder.on_failure(self._recording_failed)
        self._record = SessionRecord(recorder)

        self.seed = self.config.seed
        self.frame: RGBDFrame | None = None
        self.result: DetectionResult | None = None
        self.selected_detection: Detection | None = None
        self.selected_detection_index: int | None = None
        self.grasps: list[GraspCandidate] = []
        self.selected_grasp: GraspCandidate | None = None
        self.selected_grasp_index: int | None = None
        self.grasp_adjusted = False
        self.query_history: list[str] = []
        self._grasp_set: GraspSet | None = None
        self.last_outcome: PickOutcome | None = None
        self.episodes: list[EpisodeRecord] = []
        self.phase: PickPhase | None = None
        self._scene_cloud: (
            tuple[RGBDFrame, npt.NDArray[np.float64], npt.NDArray[np.int32], npt.NDArray[np.uint8]] | None
        ) = None
        self._tracker = ObjectTracker()
        self._object_ids: dict[int, int] = {}
        """Proposal id -> track id for the current frame's proposals (the id objects are coloured by)."""
        self._live_camera: CameraView | None = None
        self._live_feed = LiveFeed(self.config.live_camera_hz)
        self._pacer = PickPacer(self.config.pick_speed)
        self._warm_lock = threading.Lock()
        self._warm_seconds: float | None = None
        self._status = "Ready. Type what to pick and press Detect."
        self._status_is_error = False
        self._fixed = CellDescription.of(self.cell)
        self._joint_positions: npt.NDArray[np.float64] = np.zeros(0)
        self._frame_joints: npt.NDArray[np.float64] = np.zeros(0)
        """The joints when the still frame was taken: where its silhouette is drawn."""
        self._calibration = camera_pose.summary() if camera_pose is not None else NOT_CALIBRATED
        self._show_silhouette = False
        self._silhouette: tuple[RGBDFrame, ArmSilhouetteView] | None = None
        self._silhouette_lock = threading.Lock()
        """Serialises the renderer: its creation, its renders and its closing with the cell."""
        self._silhouette_renderer: ArmSilhouette | None = None
        self._record.calibration(self._calibration, camera_pose)
        self._capture()
        self._record.robot(self._fixed.robot_description, self._fixed.joint_names, self._joint_positions)
        self.cell_status = CellStatus(True)
        self._closing = threading.Event()
        self._health = threading.Thread(target=self._watch_health, name="cell-health", daemon=True)
        self._health.start()

    def _watch_health(self) -> None:
        """Say on the status line when a cell in another process goes and when it is back; commands
        meanwhile fail on their own bounded waits, so none of them hangs."""
        while not self._closing.wait(HEALTH_PERIOD_S):
            cell = self.cell
            if not isinstance(cell, ReportsHealth):
                continue
            try:
                status = cell.status()
            except Exception as exc:  # a broken check must not end the watch
                status = CellStatus(False, f"its status check failed: {exc}")
            if status.ok == self.cell_status.ok:  # said once: the reason's wording (an age) changes every second
                self.cell_status = status
                continue
            was_ok, self.cell_status = self.cell_status.ok, status
            if not status.ok:
                self._log_event(f"cell gone: {status.reason}", "WARN")
                self._publish(Refused(message=f"The cell is gone ({status.reason}). The console waits for it; "
                                              "nothing will move until it is back."))
            elif not was_ok:
                self._log_event("cell back")
                self._publish(StatusChanged(message="The cell is back. Detect again before picking."))

    def _cell_gone(self) -> str | None:
        """Why a cell in another process does not answer now (None: it does, or it is in-process)."""
        cell = self.cell
        if not isinstance(cell, ReportsHealth):
            return None
        try:
            status = cell.status()
        except Exception as exc:
            return f"its status check failed: {exc}"
        return None if status.ok else status.reason

    # ------------------------------------------------------------------ events and state
    @property
    def status(self) -> str:
        """The status line: what happened last, or why a command was refused."""
        return self._status

    def subscribe(self, callback: Callable[[SessionEvent], None]) -> Callable[[], None]:
        """Register a listener (:class:`console.events.Subscribers`); returns a function that removes it.
        Listeners run on the thread that made the change (a worker, or the cell's thread during a pick)."""
        return self._subscribers.add(callback)

    def _publish(self, event: SessionEvent) -> None:
        with self._lock:
            if event.message:
                self._status = event.message
                self._status_is_error = (
                    isinstance(event, Refused)
                    or (isinstance(event, GraspAdjusted) and not event.valid)
                    or (isinstance(event, MotionChecked) and not event.ok)
                )
        self._subscribers.publish(event)

    def _fail(self, message: str) -> SessionError:
        self._log_event(f"refused: {message}")
        self._publish(Refused(message=message))
        return SessionError(message)

    def _log_event(self, text: str, level: str = "INFO") -> None:
        """Record an operator action; the client and role it was for (``access.acting_as``)
        are appended."""
        self._record.event(with_actor(text), level)

    def announce(self, message: str) -> None:
        """Put ``message`` on the status line (a step of a longer run, e.g. "Clear the table")."""
        self._publish(StatusChanged(message=message))

    @property
    def stop_count(self) -> int:
        """How many times Stop was pressed: a run that notes it at its start can tell a Stop since."""
        return self._stop_generation

    def record_event(self, text: str, level: str = "INFO") -> None:
        """Record something that is not a command (an access decision, a login failure) in the
        session's event log."""
        self._log_event(text, level)

    def _recording_failed(self, reason: str) -> None:
        """The recorder could not write (disk full, ...): say so; the session goes on."""
        self._publish(Refused(message=f"Recording stopped: {reason}. The session goes on without recording."))

    def _check_stop(self, generation: int, what: str) -> None:
        """Raise (refused) when Stop was pressed since ``generation`` was taken."""
        if self._stop_generation != generation:
            raise self._fail(f"Stopped: {what} was cancelled by Stop; its result was discarded.")

    @contextmanager
    def _long_command(self, name: BusyCommand) -> Iterator[None]:
        with self._lock:
            if self._busy is not None:
                raise self._fail(f"Busy: {self._busy} is running. Wait for it to finish (or press Stop).")
            self._busy = name
        self._publish(Busy(command=name, message=BUSY_MESSAGES[name]))
        try:
            yield
        finally:
            with self._lock:
                self._busy = None
            release_free_memory()
            self._publish(Idle(command=name))

    @property
    def busy(self) -> BusyCommand | None:
        return self._busy

    def snapshot(self) -> SessionSnapshot:
        """A read-only picture of the whole state, consistent at one moment: what the GUI draws."""
        points, segments, colors = self._display_cloud()
        with self._lock:
            result = self.result
            frame = self.frame
            if result is not None:
                points, segments, colors = result.scene_points, result.scene_segment, result.scene_colors
            camera = self._live_camera
            if camera is None and frame is not None:
                camera = CameraView(
                    readonly(frame.rgb), frame.intrinsics, readonly(frame.cam_to_world), sim_time_s=frame.timestamp_s
                )
            detections = tuple(result.detections) if result is not None else ()
            silhouette = None
            if self._show_silhouette and self._silhouette is not None and self._silhouette[0] is frame:
                silhouette = self._silhouette[1]
            return SessionSnapshot(
                status=self._status,
                status_is_error=self._status_is_error,
                busy=self._busy,
                phase=self.phase,
                seed=self.seed,
                threshold=self.threshold,
                camera=camera,
                parse=result.parse if result is not None else None,
                detections=detections,
                detection_threshold=result.threshold if result is not None else None,
                relation_notes=tuple(result.relation_notes) if result is not None else (),
                selected_detection_index=self.selected_detection_index,
                grasps=tuple(self.grasps),
                selected_grasp_index=self.selected_grasp_index,
                grasp_adjusted=self.grasp_adjusted,
                scene_points=readonly(points),
                scene_segments=readonly(segments),
                episodes=tuple(self.episodes),
                query_history=tuple(self.query_history),
                regions=self._fixed.regions,
                robot_description=self._fixed.robot_description,
                joint_names=self._fixed.joint_names,
                joint_positions=readonly(self._joint_positions),
                last_outcome=self.last_outcome,
                scene_colors=readonly(colors),
                object_ids=MappingProxyType(dict(self._object_ids)),
                table_height=self._fixed.table_height,
                recording=self._record.path,
                pick_speed=self._pacer.speed,
                fixtures=self._fixed.fixtures,
                motion=None if self._motion is None else self._motion.preview,
                motion_planning=self._motion_target is not None and self._motion is None,
                show_arm_silhouette=self._show_silhouette,
                arm_silhouette=silhouette,
                calibration=self._calibration,
            )

    # ------------------------------------------------------------------ scene
    def _posed(self, factory: Callable[[int], WorkCell]) -> Callable[[int], WorkCell]:
        """``factory`` whose cells carry the session's camera pose (when it has one)."""
        pose = self.camera_pose
        if pose is None:
            return factory

        def build(seed: int) -> WorkCell:
            cell = factory(seed)
            try:
                apply_camera_pose(cell, pose)
            except BaseException:
                cell.close()
                raise
            return cell

        return build

    def _sim_cell(self, seed: int) -> WorkCell:
        spec = SceneSpec(seed=seed, num_objects=self.config.num_objects, graspable_only=self.config.graspable_only)
        return SimWorld(spec)

    def scene_cloud(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]:
        """The scene point cloud and its per-point segment ids (-1: table/background) for display."""
        points, segments, _ = self._display_cloud()
        return points, segments

    def _display_cloud(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32], npt.NDArray[np.uint8]]:
        """The scene cloud, its segment ids and its camera colours; before the first Detect of a frame
        the frame is proposed for display (and its objects tracked, so they keep their colours)."""
        empty = (np.zeros((0, 3)), np.zeros(0, np.int32), np.zeros((0, 3), np.uint8))
        with self._lock:
            if self.result is not None:
                return self.result.scene_points, self.result.scene_segment, self.result.scene_colors
            cached, frame, pipeline = self._scene_cloud, self.frame, self.pipeline
            if cached is not None and cached[0] is frame:
                return cached[1], cached[2], cached[3]
        if frame is None:
            return empty
        # Proposed outside the lock: it asks the cell for its fixtures, and the cell may be busy.
        try:
            proposal_set = pipeline.propose(frame)
        except Exception:
            if self.frame is frame:
                raise
            return empty  # the scene was replaced meanwhile
        points, segments, colors = proposal_set.scene_points, proposal_set.scene_segment, proposal_set.scene_colors
        with self._lock:
            if self.frame is frame:
                self._scene_cloud = (frame, points, segments, colors)
                if self.result is None:
                    self._object_ids = self._tracker.update(proposal_set.proposals)
        return points, segments, colors

    def _capture(self) -> RGBDFrame:
        frame = self.pipeline.observe()
        positions = np.array(self.cell.joint_positions(), dtype=np.float64)
        with self._lock:
            self.frame = frame
            self._scene_cloud = None
            self._live_camera = None
            self._joint_positions = positions
            self._frame_joints = positions
            show = self._show_silhouette
        self._record.frame(frame)
        if show:
            try:
                self._draw_silhouette(frame, positions)
            except Exception as exc:  # the check is the operator's aid: the new frame stands without it
                self._log_event(f"arm silhouette failed: {exc}", "WARN")
        return frame

    # ------------------------------------------------------------------ calibration check
    @property
    def show_arm_silhouette(self) -> bool:
        return self._show_silhouette

    def set_arm_silhouette(self, show: bool) -> ArmSilhouetteView | None:
        """Show (or hide) the arm's silhouette over the still camera image: the arm's URDF drawn at the
        joints the frame was taken at, through the pose the frame carries, so that a wrong camera pose
        shows as the silhouette sliding off the arm. Drawn here, on the caller's thread; returns it
        (None when hidden or when there is no frame yet: the next frame gets it)."""
        show = bool(show)
        with self._lock:
            self._show_silhouette = show
            frame, positions = self.frame, self._frame_joints
            if not show:
                self._silhouette = None
        if not show:
            self._record.arm_silhouette(None)
            self._log_event("arm silhouette off")
            self._publish(OverlayChanged(shown=False, message="Arm silhouette hidden."))
            return None
        self._log_event("arm silhouette on")
        if frame is None:
            self._publish(OverlayChanged(shown=True, message="Arm silhouette on: it is drawn on the next frame."))
            return None
        try:
            view = self._draw_silhouette(frame, positions)
        except Exception as exc:
            with self._lock:
                self._show_silhouette = False
            self._publish(OverlayChanged(shown=False))
            raise self._fail(f"Cannot draw the arm silhouette: {type(exc).__name__}: {exc}") from None
        message = view.describe() if view is not None else "Arm silhouette on."
        self._publish(OverlayChanged(shown=True, message=message))
        return view

    def _draw_silhouette(self, frame: RGBDFrame, positions: npt.NDArray[np.float64]) -> ArmSilhouetteView | None:
        """Draw the silhouette of the arm at ``positions`` on ``frame``, keep it and record it; None
        (nothing kept) when the frame was replaced or the silhouette turned off meanwhile."""
        with self._lock:
            names, cell = self._fixed.joint_names, self.cell
        with self._silhouette_lock:
            if self._silhouette_renderer is None:
                self._silhouette_renderer = ArmSilhouette(cell.describe_arm())
            drawn = self._silhouette_renderer.render(names, positions, frame.intrinsics, frame.cam_to_world)
        agrees = depth_agreement(drawn, frame.depth)
        seen = int(np.count_nonzero(drawn.mask & np.isfinite(frame.depth) & (frame.depth > 0.0)))
        on_arm = float(np.count_nonzero(agrees)) / drawn.pixel_count if seen and drawn.pixel_count else None
        view = ArmSilhouetteView(mask=drawn.mask, on_arm=on_arm, render_ms=drawn.render_ms)
        with self._lock:
            if self.frame is not frame or not self._show_silhouette:
                return None
            self._silhouette = (frame, view)
            # Under the lock, so that a silhouette turned off meanwhile is never recorded after its Clear.
            self._record.arm_silhouette(drawn.mask)
        return view

    def _close_silhouette(self) -> None:
        """The renderer holds the old cell's arm: a new cell gets its own (its arm may differ)."""
        with self._silhouette_lock:
            if self._silhouette_renderer is not None:
                self._silhouette_renderer.close()
                self._silhouette_renderer = None

    def _clear_selection(self) -> None:
        self.result = None
        self.selected_detection = None
        self.selected_detection_index = None
        self.grasps = []
        self.selected_grasp = None
        self.selected_grasp_index = None
        self.grasp_adjusted = False
        self._grasp_set = None
        self._forget_motion()

    # ------------------------------------------------------------------ motion preview
    def _forget_motion(self) -> None:
        """The selected grasp changed (or went): its preview, and any still being planned, no longer
        applies. Under the lock."""
        self._motion_generation += 1
        self._motion = None
        self._motion_target = None

    def _ask_motion(self) -> _MotionRequest | None:
        """Forget the old preview and ask for the selected grasp's (None when no valid grasp is
        selected). Under the lock; the caller submits the request (:meth:`_submit_motion`) once it
        has published the selection, so the verdict always comes after it."""
        self._forget_motion()
        grasp, index, grasp_set = self.selected_grasp, self.selected_grasp_index, self._grasp_set
        if grasp is None or index is None or grasp_set is None or not grasp.valid:
            return None
        self._motion_target = grasp
        return _MotionRequest(self._motion_generation, self._stop_generation, index, grasp, grasp_set, self.pipeline)

    def _submit_motion(self, request: _MotionRequest | None, context: str = "") -> None:
        """Plan the requested preview on the motion worker (off the caller's thread): a request that
        a newer selection superseded meanwhile costs nothing there. context: the selection's status
        message, which the verdict's message goes on from."""
        if request is None:
            return
        with self._lock:
            if request.generation != self._motion_generation:
                return
            self._motion_future = self._motion_worker.submit(self._plan_motion, replace(request, context=context))

    def _current(self, request: _MotionRequest) -> bool:
        return request.generation == self._motion_generation

    def _plan_motion(self, request: _MotionRequest) -> None:
        """Plan and check one requested motion; keep (and record, and publish) the verdict only when
        its grasp is still the selected one and Stop was not pressed meanwhile."""
        with self._lock:
            if not self._current(request):
                return
        try:
            plan = request.pipeline.make_plan(request.grasp)
            check = request.pipeline.plan_motion(plan, request.grasp_set.target)
        except PlanError as exc:
            self._motion_failed(request, f"Cannot plan this pick: {exc}")
            return
        except Exception as exc:  # a bug, or the cell went with a new scene: said, never raised into a worker
            self._motion_failed(request, f"Motion planning failed: {type(exc).__name__}: {exc}")
            return
        preview = MotionPreview.of(check, request.grasp_index, grasp_width=request.grasp.width)
        with self._lock:
            if not self._current(request):
                return
            if self._stop_generation != request.stop_generation:
                self._motion_target = None
                stopped = True
            else:
                self._motion = _CheckedMotion(check, plan, request.grasp, preview)
                stopped = False
        if stopped:
            self._fail("Stopped: motion planning was cancelled by Stop; its result was discarded.")
            return
        self._record.motion(check, request.grasp_index, preview.verdict)
        tail = "Press Execute." if check.ok else "Choose another grasp, or adjust this one."
        message = " ".join(part for part in (request.context, f"{preview.verdict}.", tail) if part)
        self._publish(MotionChecked(grasp=request.grasp_index, ok=check.ok, message=message))

    def _motion_failed(self, request: _MotionRequest, message: str) -> None:
        with self._lock:
            if not self._current(request):
                return
            self._motion_target = None
        self._fail(message)

    def wait_for_motion(self, timeout_s: float = MOTION_WAIT_S) -> bool:
        """Block until no motion preview is being planned (False on timeout): for Execute, which runs
        the preview's checked motion, and for tests."""
        with self._lock:
            future = self._motion_future
        if future is None:
            return True
        done, _ = wait_futures([future], timeout=timeout_s)
        return bool(done)

    def _selected_motion(self, grasp: GraspCandidate) -> _CheckedMotion | None:
        """The checked motion of ``grasp`` when it is still the selected grasp's preview."""
        with self._lock:
            motion = self._motion
        return motion if motion is not None and motion.grasp is grasp else None

    def new_scene(self, seed: int | None = None) -> None:
        """Replace the work cell with a freshly seeded one (a random seed when None)."""
        if seed is None:
            seed = int(np.random.default_rng().integers(0, 2**31 - 1))
        problem = seed_problem(seed)
        if problem is not None:
            raise self._fail(problem)
        seed = int(seed)
        with self._long_command("new scene"):
            with self._lock:  # the old cell's frame, selection and object tracks go with it
                self.frame = None
                self._clear_selection()
                self._tracker.reset()
                self._object_ids = {}
            self.wait_for_motion()  # a preview being planned on the old cell finishes before it closes
            # Close first: only one live sim world per process gets the (faster) EGL renderer.
            self.cell.close()
            try:
                self._set_cell(self._cell_factory(seed))
            except Exception as exc:
                self._set_cell(self._cell_factory(self.seed))
                self._capture()
                raise self._fail(f"Could not build scene {seed}: {exc}; kept seed {self.seed}.") from None
            with self._lock:
                self.seed = seed
            self._log_event(f"new scene seed={seed}")
            self._capture()
            self._record.robot_pose(self._fixed.joint_names, self._joint_positions)
        self._publish(SceneChanged(seed=seed, message=f"New scene (seed {seed})."))

    def _set_cell(self, cell: WorkCell) -> None:
        self.pipeline.close()  # its twin and motion caches were the old cell's
        self._close_silhouette()
        self.cell = cell
        self.pipeline = PickPipeline(cell, self.detector, motion=MotionConfig(speed_scale=self.config.speed_scale))
        fixed = CellDescription.of(cell)
        with self._lock:
            self._fixed = fixed

    def reset(self) -> None:
        """Rebuild the current scene as it was at the start (same seed)."""
        self.new_scene(self.seed)

    # ------------------------------------------------------------------ detect
    @property
    def threshold(self) -> float:
        return self.detector.threshold

    def set_threshold(self, value: float) -> None:
        """Set the detection score threshold (calibrated score in [0, 1]); applies from the next Detect."""
        if number_problem(value, "Threshold", 0.0, 1.0) is not None:
            raise self._fail(f"Threshold must be between 0 and 1, got {value!r}.")
        self.detector.threshold = float(value)
        self._log_event(f"threshold {value:.2f}")
        self._publish(
            ThresholdChanged(threshold=float(value), message=f"Threshold set to {value:.2f}; press Detect to apply.")
        )

    @property
    def pick_speed(self) -> float | None:
        return self._pacer.speed

    def set_pick_speed(self, speed: float | None) -> None:
        """How fast a pick runs: at most ``speed`` sim seconds per wall second (1: real time), or
        None for as fast as the cell runs. Applies from the next control step, a running pick included."""
        if speed is not None and number_problem(speed, "Pick speed", 0.1, 100.0) is not None:
            raise self._fail(f"Pick speed must be between 0.1 and 100 (or as fast as possible), got {speed!r}.")
        self._pacer.set_speed(None if speed is None else float(speed))
        label = "as fast as possible" if speed is None else f"x{float(speed):g} real time"
        self._log_event(f"pick speed {label}")
        self._publish(StatusChanged(message=""))  # the speed shows in the GUI; the status line stays

    def detect(self, query: str) -> DetectionResult:
        """Find the objects that match a plain-words query in a fresh camera frame.

        Several queries at once are separated by ';' ("red cube; blue ball"): the frame's proposals
        and crop embeddings are computed once and the detections of all queries are merged.
        """
        problem = text_problem(query)
        if problem is not None:
            raise self._fail(problem)
        try:
            queries = self.pipeline.parse_queries(query)
        except QueryError as exc:
            raise self._fail(str(exc)) from None
        generation = self._stop_generation
        with self._long_command("detect"):
            with self._warm_lock:  # a warm-up still running finishes first (it shares the models)
                pass
            gone = self._cell_gone()
            if gone is not None:  # its last frame may still look fresh: not one to pick from
                raise self._fail(f"Cannot detect: the cell is gone ({gone}). Detect again once it is back.")
            try:
                frame = self._capture()
            except CellUnavailable as exc:
                raise self._fail(f"Cannot detect: {exc}") from None
            self._record.query(query, parse_query(queries[0]) if len(queries) == 1 else None)
            self._log_event(f"detect query={query!r}")
            try:
                result = self.pipeline.detect(frame, query)
            except QueryError as exc:
                raise self._fail(str(exc)) from None
            self._check_stop(generation, "the detection")
            object_ids = self._tracker.update(result.proposals)
            with self._lock:
                self._clear_selection()
                self.result = result
                self._object_ids = object_ids
                self._remember(query)
            self._record.detections(result, object_ids)
        if not result.detections:
            best = max((d.score for d in result.all_scores), default=0.0)
            if not result.proposals:
                message = "No objects found on the table."
            else:
                message = (
                    f"Nothing matches '{result.parse.target_phrase}' (threshold {result.threshold:.2f}, "
                    f"{len(result.proposals)} objects seen). "
                    + (f"Closest: {result.closest_text()}." if result.closest else f"Best score {best:.2f}.")
                    + (f" {result.white_balance_text()}" if result.white_balance_gains else "")
                )
            self._publish(DetectionsFound(query=query, count=0, message=message))
            return result
        self._publish(
            DetectionsFound(
                query=query,
                count=len(result.detections),
                message=(
                    f"{len(result.detections)} detection(s) for '{result.parse.target_phrase}' "
                    f"({result.timings_ms.get('total', 0.0):.0f} ms)."
                    + (f" {result.edge_text()}" if result.edge_text() else "")
                    + (f" {result.white_balance_text()}" if result.white_balance_gains else "")
                ),
            )
        )
        self.select_detection(0)
        return result

    def _remember(self, query: str) -> None:
        if query in self.query_history:
            self.query_history.remove(query)
        self.query_history.insert(0, query)
        del self.query_history[HISTORY_LENGTH:]

    def select_detection_at_pixel(self, u: float, v: float) -> list[GraspCandidate]:
        """Select the detection under an image click (the operator clicked on the camera image)."""
        problem = number_problem(u, "Pixel column", -MAX_PIXEL, MAX_PIXEL) or number_problem(
            v, "Pixel row", -MAX_PIXEL, MAX_PIXEL
        )
        if problem is not None:
            raise self._fail(problem)
        result = self.result
        index = result.detection_at_pixel(u, v) if result is not None else None
        if index is None:
            raise self._fail(f"No detection at pixel ({u:.0f}, {v:.0f}): click inside a highlighted object.")
        return self.select_detection(index)

    def select_detection(self, index: int) -> list[GraspCandidate]:
        """Choose one of the current detections and plan grasp candidates for it."""
        problem = index_problem(index, "Detection")
        if problem is not None:
            raise self._fail(problem)
        index = int(index)
        generation = self._stop_generation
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
        with self._lock:
            self._planning += 1
        try:
            grasp_set = self.pipeline.plan(frame, self.pipeline.target_from_detection(frame, result, detection))
        finally:
            with self._lock:
                self._planning -= 1
        self._check_stop(generation, "grasp planning")
        grasps = list(grasp_set.candidates)
        best = next((i for i, g in enumerate(grasps) if g.valid), None)  # candidates come best valid first
        with self._lock:
            if self.result is not result:
                raise self._fail("The detections changed while the grasps were being planned.")
            self.selected_detection = detection
            self.selected_detection_index = index
            self.grasps = grasps
            self.selected_grasp = None if best is None else grasps[best]
            self.selected_grasp_index = best
            self.grasp_adjusted = False
            self._grasp_set = grasp_set
            motion = self._ask_motion()
        self._record.grasps(grasps)
        if best is not None:
            self._record.chosen_grasp(grasps[best])
        self._log_event(f"select detection {index} (proposal {target_id}, score {detection.score:.2f})")
        valid = sum(g.valid for g in grasps)
        context = ""
        if best is not None:
            self._log_event(f"select grasp {best} (the best valid): {grasps[best].summary()}")
            context = (
                f"Detection {index} selected: {valid} of {len(grasps)} grasps valid; the best (#{best}, score "
                f"{grasps[best].score:.2f}) is selected ({grasp_set.plan_ms:.0f} ms)."
            )
            message = f"{context} Press Execute, or choose another."
        else:
            reason = grasps[0].refusal if grasps else "no candidates could be generated"
            message = f"Detection {index} selected, but no grasp is valid: {reason}"
        self._publish(
            GraspsPlanned(detection=index, valid=valid, total=len(grasps), selected=best, message=message)
        )
        self._submit_motion(motion, context)
        return grasps

    def select_grasp(self, index: int) -> GraspCandidate:
        problem = index_problem(index, "Grasp")
        if problem is not None:
            raise self._fail(problem)
        index = int(index)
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
            # The grasp already selected keeps its preview (or the one being planned for it).
            motion = None if grasp is self._motion_target else self._ask_motion()
        self._record.chosen_grasp(grasp)
        self._log_event(f"select grasp {index}: {grasp.summary()}")
        if grasp.valid:
            context = f"Grasp {index} selected (score {grasp.score:.2f})."
            message = f"{context} Press Execute."
        else:
            context = ""
            message = f"Grasp {index} selected but refused: {grasp.refusal}"
        self._publish(GraspSelected(grasp=index, valid=grasp.valid, message=message))
        self._submit_motion(motion, context)
        return grasp

    def adjust_grasp(self, pose: npt.ArrayLike, *, log: bool = True) -> GraspCandidate:
        """Re-check and re-score an operator-adjusted pose of the selected grasp (the gizmo).

        The adjusted grasp replaces the selection; it may be refused (with the reason), in which case
        Execute refuses it until it is moved back to a valid pose. ``log=False`` skips the recording
        while dragging; the GUI logs the final pose when the drag ends (:meth:`log_adjustment`).
        """
        problem = rigid_transform_problem(pose)
        if problem is not None:
            raise self._fail(f"The adjusted grasp pose is refused: {problem}")
        pose = np.asarray(pose, dtype=np.float64)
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
            if self.selected_grasp_index != index or self._grasp_set is not grasp_set:
                raise self._fail("The selection changed while the grasp was being re-scored.")
            self.grasps[index] = adjusted
            self.selected_grasp = adjusted
            self.grasp_adjusted = True
            # While dragging (log False) the preview is only dropped: a motion per pose of a drag
            # would keep the planner busy with poses already left; the drag's end asks for one.
            motion = self._ask_motion() if log else None
            if not log:
                self._forget_motion()
        if log:
            self._log_adjustment(before.pose, adjusted)
        state = f"valid, score {adjusted.score:.2f}" if adjusted.valid else f"refused: {adjusted.refusal}"
        self._publish(GraspAdjusted(grasp=index, valid=adjusted.valid, message=f"Adjusted grasp {index}: {state}."))
        self._submit_motion(motion, f"Adjusted grasp {index}: {state}.")
        return adjusted

    def log_adjustment(self, from_pose: npt.ArrayLike, to: GraspCandidate | None = None) -> None:
        """Record an operator adjustment (from pose -> to pose, with the new verdict), and plan the
        motion preview of the grasp where the drag left it.

        to: the adjusted grasp (default: the selected one; nothing is logged when none is).
        """
        self._log_adjustment(from_pose, to)
        with self._lock:
            motion = self._ask_motion() if self._motion_target is not self.selected_grasp else None
        if motion is not None:
            self._submit_motion(motion, f"Adjusted grasp {motion.grasp_index} (score {motion.grasp.score:.2f}).")

    def _log_adjustment(self, from_pose: npt.ArrayLike, to: GraspCandidate | None = None) -> None:
        to = to if to is not None else self.selected_grasp
        if to is None:
            return

        def where(pose: npt.ArrayLike) -> str:
            return "[" + ", ".join(f"{v:.3f}" for v in np.asarray(pose)[:3, 3]) + "]"

        verdict = f"score {to.score:.2f}" if to.valid else f"refused: {to.refusal}"
        self._log_event(f"adjust grasp {self.selected_grasp_index} from {where(from_pose)} to {where(to.pose)} ({verdict})")
        self._record.chosen_grasp(to)

    # ------------------------------------------------------------------ execute
    def stop(self) -> None:
        """Stop preempts: a running execution stops at the next control step; a detect or a grasp
        plan that is running has its result discarded (and with it anything it would lead to)."""
        with self._lock:
            self._stop_generation += 1
            busy, planning = self._busy, self._planning
            motion_planning = self._motion_target is not None and self._motion is None
        if busy == "execute":
            self._stop.set()
            self._log_event("stop requested")
            self._publish(StatusChanged(message="Stopping..."))
        elif busy == "detect" or planning or motion_planning:
            what = "detection" if busy == "detect" else "grasp planning" if planning else "motion planning"
            self._log_event(f"stop requested during {what}")
            self._publish(StatusChanged(message=f"Stopping: the running {what} will be discarded..."))

    def execute(self) -> PickOutcome:
        """Run the pick/place plan for the selected grasp; the outcome comes from physics."""
        generation = self._stop_generation
        with self._lock:
            grasp = self.selected_grasp
            detection = self.selected_detection
            grasp_set = self._grasp_set
            query = self.result.parse.text if self.result is not None else ""
        if grasp is None or detection is None or grasp_set is None:
            raise self._fail("Nothing selected: detect an object and select a grasp before Execute.")
        if not grasp.valid:
            raise self._fail(f"Grasp refused: {grasp.refusal}")
        self.wait_for_motion()  # the preview being planned for this grasp is the motion to run
        motion = self._selected_motion(grasp)
        if motion is not None and not motion.check.ok:
            raise self._fail(f"Motion refused: {motion.check.reason}")
        if motion is not None:
            plan: PickPlan = motion.plan
        else:
            with self._lock:
                self._planning += 1
            try:
                plan = self.pipeline.make_plan(grasp)
            except PlanError as exc:
                raise self._fail(f"Cannot plan this pick: {exc}") from None
            finally:
                with self._lock:
                    self._planning -= 1
        self._check_stop(generation, "the pick (before the arm moved)")
        gone = self._cell_gone()
        if gone is not None:
            raise self._fail(f"Cannot execute: the cell is gone ({gone}). Nothing moved.")
        with self._long_command("execute"):
            self._stop.clear()
            self._check_stop(generation, "the pick (before the arm moved)")
            self._log_event(f"execute grasp on proposal {detection.proposal.proposal_id}")
            execute_step = self._record.step
            object_id = self._object_ids.get(detection.proposal.proposal_id)
            watcher = self._watcher()
            on_step: Callable[[ExecutionStep], None] = watcher.step
            if motion is not None:  # the replay shows the planned joints beside the executed ones
                on_step = self._record.with_planned_joints(watcher.step, motion.preview)
            started = time.perf_counter()
            try:
                outcome = self.pipeline.execute(
                    plan, grasp_set.target, check=None if motion is None else motion.check,
                    on_step=on_step, on_phase=watcher.phase, stop=self._stop,
                )
            except TargetError as exc:
                raise self._fail(f"Cannot execute: {exc}.") from None
            except CellUnavailable as exc:  # gone between the check above and the first goal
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
                    object_id=object_id,
                    recording_step=execute_step,
                )
                self.last_outcome = outcome
                self.phase = None
                self.episodes.append(record)
                self._clear_selection()
            self._record.episode(record, grasp, outcome)
            if object_id is not None:  # the object keeps its id (and colour) wherever it went
                self._tracker.relocate(object_id, outcome.object_final_position)
            self._capture()
        self._publish(
            PickFinished(
                episode=record.episode,
                success=outcome.success,
                failed_phase=outcome.failed_phase,
                failure=outcome.failure,
                message=outcome.describe(),
            )
        )
        return outcome

    def declutter(
        self, query: str | None = None, *, max_attempts: int = DEFAULT_MAX_ATTEMPTS,
        max_consecutive_failures: int = DEFAULT_MAX_CONSECUTIVE_FAILURES,
    ) -> DeclutterReport:
        """Clear the table one pick after another: every object (``query`` None or empty), or every
        match of ``query`` (:func:`console.declutter.clear_table`: the pipeline's table-clearing
        policy over this session's own commands, each pick its own episode)."""
        return clear_table(self, query, max_attempts=max_attempts, max_consecutive_failures=max_consecutive_failures)

    def _watcher(self) -> PickWatcher:
        """The step and phase callbacks of the pick about to run (console.watching)."""

        def on_joints(positions: npt.NDArray[np.float64]) -> None:
            with self._lock:
                self._joint_positions = positions

        def on_phase(phase: PickPhase) -> None:
            with self._lock:
                self.phase = phase

        def on_live_view(view: CameraView) -> None:
            with self._lock:
                self._live_camera = view

        with self._lock:
            frame = self.frame
        resolution = None if frame is None else (int(frame.intrinsics.width), int(frame.intrinsics.height))
        return PickWatcher(
            self.cell, self._record, feed=self._live_feed, pacer=self._pacer, stop=self._stop,
            preview_scale=self.config.live_camera_scale, camera_resolution=resolution, publish=self._publish,
            log_event=self._log_event, on_joints=on_joints, on_phase=on_phase, on_live_view=on_live_view,
        )

    # ------------------------------------------------------------------ warm-up
    def warm_up(self) -> float:
        """Run detection and grasp planning once on the current frame, off the record (nothing is
        logged, published or kept), so that the operator's first Detect is as fast as the later
        ones: model weights, traced graphs, text embeddings and allocator pools are ready. Returns
        the seconds it took (0 when already warm). Any thread; a Detect that starts meanwhile waits
        for it to finish."""
        with self._warm_lock:
            if self._warm_seconds is not None:
                return 0.0
            started = time.perf_counter()
            try:
                with self._lock:
                    frame, pipeline = self.frame, self.pipeline
                pipeline.warm_up(frame)
            except Exception:  # warming is an optimisation; Detect reports the real errors
                pass
            self._warm_seconds = time.perf_counter() - started
            release_free_memory()
            return self._warm_seconds

    # ------------------------------------------------------------------ shutdown
    def close(self) -> None:
        self._closing.set()
        with self._lock:
            self._forget_motion()
        self._motion_worker.shutdown(wait=True, cancel_futures=True)
        self._record.close()
        self.pipeline.close()
        self._close_silhouette()
        self.cell.close()
