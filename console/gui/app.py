"""The viser GUI: a thin layer over :class:`console.session.Session`.

Features:
- Query box with history, several queries at once (separated by ';'), Detect, a threshold slider,
  the parsed query shown (target phrase, relations).
- The camera image, large, in a panel docked left of the 3D view, with each detection's mask
  tinted in its object's colour, its box and score; live (throttled) while the arm
  moves. The still frame (not the live ones: each would re-render the 3D view) is drawn on the camera's (thin) frustum in 3D, where a click on an object
  selects it (viser 1.1's GUI image takes no clicks); its 3D box or the list select it too.
- One colour per object, stable across frames and picks (the session tracks objects), shared by
  the overlay, the 3D boxes, the detection list, the segment colours and the recording.
- 3D: the scene point cloud in the camera's colours (or object colours: View > Cloud, key C), each
  detection's 3D box (the selected one solid with a white outline), the arm drawn from its URDF and
  moving with the cell's joints, the table and tray as solid boxes in their colours, the camera
  frustum; a default viewpoint that frames the table, and a button (key V) to look through the camera.
- Grasp candidates as gripper glyphs coloured by score: valid ones always, refused ones (red) on
  demand (View > Refused grasps, key G); the selected grasp thick, with its score parts; a
  transform gizmo on it, re-scored live while dragging (green valid, red refused with the reason),
  like MoveIt's IK-validity colouring.
- The selected grasp's whole motion, planned and checked in the twin before anything moves, shown as a
  translucent ghost arm; the Motion panel says the verdict, scrubs the ghost through the motion's
  time and plays it once (Play).
- A calibration check (View > Arm silhouette, key O): the arm's model drawn over the still camera
  image at the joints the frame was taken at; a wrong camera pose shows as the silhouette sliding off
  the arm. The View panel says which camera pose the session works with (a calibration's summary).
- Execute / Stop with a progress bar that follows the pick, New scene (seeded or random), Reset, a
  status line and the last episodes' outcomes with the recording step of each.
- Keys: Enter in the query box detects, E executes, Esc stops, H shows the short help panel
  (:mod:`console.gui.keys`).

Incremental drawing: each event names the parts it may have changed, and each part sends only
what differs from what it drew last (by content), so a Detect on an unchanged scene sends the new
overlay, boxes, grasps and lists, never the cloud again. The models warm up in the background when
the server starts (``Session.warm_up``), so the first Detect is as fast as the rest.

How it runs: every button hands its command to a worker thread, so the GUI never freezes. The
session publishes typed events (:mod:`console.events`); the GUI's handler only notes what needs
redrawing, and one drawing thread redraws that from the latest ``Session.snapshot()`` (several
events in a row cost one redraw). The GUI uses nothing of the session but its snapshot, its
commands and its events: it never reaches into the work cell. All browser tabs share one session,
so they see one state.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Literal

import numpy as np
import numpy.typing as npt
import viser

from console.events import SessionEvent
from console.gui.keys import HelpPanel, Shortcuts
from console.gui.panels import (
    MAIN_PANEL_WIDTH_PX,
    CameraPanel,
    EpisodesPanel,
    ExecutePanel,
    GraspPanel,
    MotionPanel,
    QueryPanel,
    ScenePanel,
    StatusPanel,
    ViewPanel,
)
from console.gui.scene_view import (
    CLOUD_COLOURS,
    CloudColours,
    DragPhase,
    SceneView,
    annotate_camera_image,
    camera_key,
)
from console.session import Session, SessionError
from console.snapshot import MotionPreview, SessionSnapshot
from core.grasp import PICK_PHASES

if TYPE_CHECKING:
    from access import AccessGate

Part = Literal[
    "all", "status", "query", "lists", "camera", "cloud", "objects", "grasps", "grasp", "gizmo", "robot",
    "fixtures", "episodes", "view", "motion",
]
"""What a redraw covers: everything; the status line, progress and buttons; the query panel (history,
threshold, parse); the detection and grasp lists and details; the camera image (panel and 3D); the
scene cloud; the detections' 3D boxes; the grasp glyphs; the selected glyph alone (while it is
dragged); the gizmo; the arm's joints (and the progress bar); table and tray; the episodes; the view
settings; the motion preview (the Motion panel and the ghost arm)."""
ALL_PARTS: frozenset[Part] = frozenset(
    ("status", "query", "lists", "camera", "cloud", "objects", "grasps", "gizmo", "robot", "fixtures", "episodes",
     "view", "motion")
)
DEFAULT_PICK_SPEED = 2.0
"""A pick in the console runs at twice real time: quick, and slow enough that the page keeps up with
the live camera and the arm (faster, the sim's stepping takes the cores the browser needs to draw)."""
ROBOT_DRAW_PERIOD_S = 0.06
"""The arm is redrawn at most this often during a pick: smooth enough to follow, and each pose makes the
browser re-render the 3D view, which (software WebGL) is what the page's main thread spends most on."""
PHASE_NOMINAL_S = 2.0
"""Sim seconds a pick phase takes, about: the progress bar moves on within a phase by this."""
PLAY_PERIOD_S = ROBOT_DRAW_PERIOD_S
"""A playing motion preview poses the ghost this often (as often as the arm is drawn during a pick)."""
MAX_QUEUED_COMMANDS = 4
"""Commands waiting for a worker beyond this are dropped with a message (a burst of clicks must
not leave minutes of queued work behind)."""


def parts_for(event: SessionEvent) -> set[Part]:
    """What an event may make stale on screen (each part then sends only what really changed)."""
    kind = event.kind
    if kind == "joints":
        return {"robot"}
    if kind == "camera":
        return {"camera"}
    if kind == "overlay":
        return {"status", "camera", "view"}
    if (event.kind == "busy" or event.kind == "idle") and event.command == "execute":
        return {"status", "cloud", "gizmo", "motion"}  # the lighter cloud, no gizmo and no ghost while the arm moves
    if kind == "phase":
        return {"status"}
    if kind in ("busy", "idle", "status", "refused", "motion"):
        return {"status", "motion"}  # a refusal may end a motion being planned
    if kind == "threshold":
        return {"status", "query"}
    if kind == "adjusted":
        return {"grasp", "lists", "status", "motion"}
    if kind == "detections":
        return {"status", "query", "lists", "camera", "cloud", "objects", "grasps", "gizmo", "motion"}
    if kind == "grasps":
        return {"status", "lists", "camera", "objects", "grasps", "gizmo", "motion"}
    if kind == "selection":
        return {"status", "lists", "grasps", "gizmo", "motion"}
    if kind == "outcome":
        return {"status", "query", "lists", "camera", "cloud", "objects", "grasps", "gizmo", "robot", "episodes",
                "motion"}
    return {"all"}


class DrawStats:
    """Per-part drawing times (thread-safe): count, total and max seconds."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._parts: dict[str, list[float]] = {}

    def add(self, part: str, seconds: float) -> None:
        with self._lock:
            entry = self._parts.setdefault(part, [0, 0.0, 0.0])
            entry[0] += 1
            entry[1] += seconds
            entry[2] = max(entry[2], seconds)

    def summary(self, reset: bool = False) -> dict[str, dict[str, float]]:
        with self._lock:
            parts = {k: list(v) for k, v in self._parts.items()}
            if reset:
                self._parts.clear()
        return {
            part: {"count": n, "total_s": round(total, 4), "mean_ms": round(1e3 * total / n, 2), "max_ms": round(1e3 * worst, 2)}
            for part, (n, total, worst) in sorted(parts.items())
            if n
        }


class ConsoleGui:
    """Binds one viser server to one session.

    The public methods are the operator's commands (what the panels call); each returns at once
    and runs on a worker thread.
    """

    def __init__(self, session: Session, server: viser.ViserServer, access: AccessGate | None = None) -> None:
        """access: who may command (:class:`access.AccessGate`); None lets every client command (tests)."""
        self.session = session
        self.server = server
        self.access = access
        self._queued = 0
        self._queue_lock = threading.Lock()
        self._worker = ThreadPoolExecutor(max_workers=2, thread_name_prefix="console-work")
        self._gizmo_lock = threading.Lock()
        self._gizmo_pending: npt.NDArray[np.float64] | None = None
        self._gizmo_finish: npt.NDArray[np.float64] | None = None
        self._gizmo_running = False
        self._drag_from: npt.NDArray[np.float64] | None = None

        snapshot = session.snapshot()
        gui = server.gui
        gui.configure_theme(control_width="large", show_share_button=False)  # no public tunnels
        gui.add_markdown("**Open-vocabulary pick console** — type what to pick, check the grasp, Execute.")
        self.help_panel = HelpPanel(gui)
        self.query_panel = QueryPanel(gui, self, snapshot)
        self.status_panel = StatusPanel(gui)
        self.camera_panel = CameraPanel(gui, self)
        self.grasp_panel = GraspPanel(gui, self)
        self.motion_panel = MotionPanel(gui, self)
        self.execute_panel = ExecutePanel(gui, self)
        self.view_panel = ViewPanel(gui, self)
        self.scene_panel = ScenePanel(gui, self, snapshot)
        with self.camera_panel.tab:  # under the camera image, where the left column has room
            self.episodes_panel = EpisodesPanel(gui, expand=True)
        self.shortcuts = Shortcuts(gui, self)
        gui.main_panel.dock_right()
        gui.main_panel.set_width(MAIN_PANEL_WIDTH_PX)
        self._cloud_colours: CloudColours = "rgb"
        self._show_refused = False
        self._through_camera: set[int] = set()
        """Clients looking through the camera (V toggles back to the table)."""
        self._progress: tuple[str, float, float] | None = None
        """The running pick's (phase, sim time the phase started, latest sim time), from its joint events."""
        self._motion_lock = threading.Lock()
        self._motion_shown: MotionPreview | None = None
        """The motion preview on screen: a new one (another object) starts at its focus time."""
        self._motion_time = 0.0
        self._playing = False
        self.scene_view = SceneView(
            server, on_select_detection=self.select_detection, on_pixel=self.select_at_pixel, on_gizmo=self._on_gizmo
        )
        problem = self.scene_view.load_robot(snapshot.robot_description)
        if problem is not None:
            self.scene_panel.show_note(f"({problem})")

        self._pending: set[Part] = {"all"}
        self._camera_key: object = None
        self._drawing = False
        self._closed = False
        self._last_robot_draw = 0.0
        self._draw_stats = DrawStats()
        self._wake = threading.Condition()
        self._drawer = threading.Thread(target=self._draw_loop, name="console-draw", daemon=True)
        self._drawer.start()
        self._unsubscribe = session.subscribe(self._on_event)
        if access is not None:  # everyone may stop the arm and move their own viewpoint
            access.attach(
                anyone=[
                    self.execute_panel.stop_button,
                    self.shortcuts.commands["escape"],
                    self.shortcuts.commands["V"],
                    self.view_panel.camera_button,
                    self.view_panel.home_button,
                ],
            )

    # ---------------------------------------------------------------- commands
    def _run(self, work: Callable[[], object]) -> None:
        """Run a session command off the GUI thread; its refusals are already in the status.

        With an access gate the command runs only for the operator who holds control, on their
        behalf (recorded with client and role)."""
        if self.access is not None:
            allowed = self.access.wrap(work)
            if allowed is None:
                return  # refused: the gate told the client and recorded it
            work = allowed
        with self._queue_lock:
            if self._queued >= MAX_QUEUED_COMMANDS:
                self.status_panel.show_error("Too many commands are waiting: this one was dropped. Wait a moment.")
                if self.access is not None:
                    self.access.refuse_queue_full()
                return
            self._queued += 1

        def guarded() -> None:
            with self._queue_lock:
                self._queued -= 1
            try:
                work()
            except SessionError:
                pass  # the session published the message
            except Exception as exc:  # any bug must reach the operator, not kill the worker
                self.status_panel.show_error(f"Internal error: {type(exc).__name__}: {exc}")
                raise

        self._worker.submit(guarded)

    def detect(self, query: str) -> None:
        self._run(lambda: self.session.detect(query))

    def set_threshold(self, value: float) -> None:
        self._run(lambda: self.session.set_threshold(value))

    def select_detection(self, index: int) -> None:
        self._run(lambda: self.session.select_detection(index))

    def select_at_pixel(self, u: float, v: float) -> None:
        self._run(lambda: self.session.select_detection_at_pixel(u, v))

    def select_grasp(self, index: int) -> None:
        self._run(lambda: self.session.select_grasp(index))

    def execute(self) -> None:
        self._run(self.session.execute)

    def declutter(self) -> None:
        query = self.query_panel.query.value
        self._run(lambda: self.session.declutter(query))

    def stop(self) -> None:
        if self.access is not None:  # Stop is for everyone, recorded with who pressed it
            self.access.run_now(self.session.stop)
        else:
            self.session.stop()

    def new_scene(self, seed: int | None) -> None:
        self._run(lambda: self.session.new_scene(seed))

    def reset(self) -> None:
        self._run(self.session.reset)

    def set_pick_speed(self, speed: float | None) -> None:
        self._run(lambda: self.session.set_pick_speed(speed))

    # ---------------------------------------------------------------- motion preview (GUI only)
    def scrub_motion(self, time_s: float) -> None:
        """Show the ghost at ``time_s`` into the motion preview on screen."""
        with self._motion_lock:
            if self._playing:
                return  # the playing preview owns the time until it ends
            self._motion_time = max(0.0, float(time_s))
        self.request_redraw({"motion"})

    def play_motion(self) -> None:
        """Play the motion preview on screen once, at real time, on a thread of its own; it stops
        when the preview changes (another grasp, a new plan, a pick)."""
        with self._motion_lock:
            preview = self._motion_shown
            if preview is None or not preview.has_samples or self._playing:
                return
            self._playing = True
        threading.Thread(target=self._play, args=(preview,), name="console-play-motion", daemon=True).start()

    def _play(self, preview: MotionPreview) -> None:
        started = time.monotonic()
        try:
            while not self._closed:
                t = min(time.monotonic() - started, preview.duration_s)
                with self._motion_lock:
                    if self._motion_shown is not preview:
                        return
                    self._motion_time = t
                self.scene_view.pose_ghost(preview, t)
                self.request_redraw({"motion"})  # the slider and the caption follow
                if t >= preview.duration_s:
                    return
                time.sleep(PLAY_PERIOD_S)
        finally:
            with self._motion_lock:
                self._playing = False
            self.request_redraw({"motion"})

    @property
    def motion_playing(self) -> bool:
        return self._playing

    def warm_up(self) -> None:
        """Warm the session's models up in the background (the first Detect waits for it)."""
        self._worker.submit(self.session.warm_up)

    # ---------------------------------------------------------------- view settings (GUI only)
    def set_cloud_colours(self, mode: str) -> None:
        if mode in CLOUD_COLOURS and mode != self._cloud_colours:
            self._cloud_colours = mode  # type: ignore[assignment]  # checked against CLOUD_COLOURS
            self.request_redraw({"cloud", "view"})

    def toggle_cloud_colours(self) -> None:
        self.set_cloud_colours("segments" if self._cloud_colours == "rgb" else "rgb")

    def set_show_refused(self, show: bool) -> None:
        if bool(show) != self._show_refused:
            self._show_refused = bool(show)
            self.request_redraw({"grasps", "view"})

    def toggle_refused(self) -> None:
        self.set_show_refused(not self._show_refused)

    def set_arm_silhouette(self, show: bool) -> None:
        """The session's setting (it draws the silhouette and records it), on a worker: a render takes
        tens of milliseconds, too long for the GUI's thread."""
        self._run(lambda: self.session.set_arm_silhouette(show))

    def toggle_arm_silhouette(self) -> None:
        self.set_arm_silhouette(not self.session.snapshot().show_arm_silhouette)

    def _clients(self, client: viser.ClientHandle | None) -> list[viser.ClientHandle]:
        return [client] if client is not None else list(self.server.get_clients().values())

    def look_through_camera(self, client: viser.ClientHandle | None) -> None:
        for c in self._clients(client):
            if self.scene_view.camera_view(c):
                self._through_camera.add(c.client_id)

    def look_at_table(self, client: viser.ClientHandle | None) -> None:
        for c in self._clients(client):
            self.scene_view.home_view(c)
            self._through_camera.discard(c.client_id)

    def toggle_viewpoint(self, client: viser.ClientHandle | None) -> None:
        for c in self._clients(client):
            if c.client_id in self._through_camera:
                self.look_at_table(c)
            else:
                self.look_through_camera(c)

    def toggle_help(self) -> None:
        self.help_panel.toggle()

    # ---------------------------------------------------------------- gizmo
    def _on_gizmo(self, phase: DragPhase, pose: npt.NDArray[np.float64]) -> None:
        """Every pose is re-scored while dragging, latest first: a pose that arrives while one is
        being re-scored replaces any waiting one (nothing queues). The drag is recorded at its end."""
        start_pose = None
        if phase == "start":
            grasp = self.session.snapshot().selected_grasp
            start_pose = None if grasp is None else grasp.pose.copy()
        with self._gizmo_lock:
            if phase == "start":
                self._drag_from = start_pose
            self._gizmo_pending = pose
            if phase == "end" and self._drag_from is not None:
                self._gizmo_finish, self._drag_from = self._drag_from, None
            if self._gizmo_running:
                return  # the running job picks the newest pose up
            self._gizmo_running = True
        loop = self._gizmo_loop if self.access is None else self.access.wrap(self._gizmo_loop, "gizmo")
        if loop is None:
            with self._gizmo_lock:
                self._gizmo_running = False
            return
        self._worker.submit(loop)

    def _gizmo_loop(self) -> None:
        while True:
            with self._gizmo_lock:
                pose, self._gizmo_pending = self._gizmo_pending, None
                finish = None
                if pose is None:
                    finish, self._gizmo_finish = self._gizmo_finish, None
                    if finish is None:
                        self._gizmo_running = False
                        return
            try:
                if pose is not None:
                    self.session.adjust_grasp(pose, log=False)
                elif finish is not None:
                    self.session.log_adjustment(finish)
            except SessionError:
                continue  # the session has put the reason in the status line

    # ---------------------------------------------------------------- drawing
    def _on_event(self, event: SessionEvent) -> None:
        """Runs on the session's thread: only note what to redraw, never wait here."""
        if event.kind == "joints":
            phase, started, _ = self._progress or ("", 0.0, 0.0)
            if phase != event.phase:
                started = event.sim_time_s
            self._progress = (event.phase, started, event.sim_time_s)
        elif event.kind == "idle" and event.command == "execute":
            self._progress = None
        self.request_redraw(parts_for(event))

    def progress(self, snapshot: SessionSnapshot) -> float | None:
        """Percent done of the running pick: its phase, and how far into it (by sim time)."""
        if snapshot.phase is None or snapshot.phase not in PICK_PHASES:
            return None
        index = PICK_PHASES.index(snapshot.phase)
        within = 0.0
        if self._progress is not None and self._progress[0] == snapshot.phase:
            within = min(0.95, (self._progress[2] - self._progress[1]) / PHASE_NOMINAL_S)
        return 100.0 * (index + within) / len(PICK_PHASES)

    def request_redraw(self, parts: set[Part] | None = None) -> None:
        with self._wake:
            self._pending |= parts or {"all"}
            self._wake.notify_all()

    def wait_drawn(self, timeout_s: float = 10.0) -> bool:
        """Block until every requested redraw is on screen (for tests); False on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._wake:
            while self._pending or self._drawing:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._wake.wait(left)
        return True

    def _draw_loop(self) -> None:
        while True:
            with self._wake:
                while not self._pending and not self._closed:
                    self._wake.wait()
                if self._closed:
                    return
                parts, self._pending = self._pending, set()
                self._drawing = True
            try:
                self._draw(parts)
            except Exception as exc:  # a drawing bug is shown, and the next event draws again
                self.status_panel.show_error(f"Internal error while drawing: {type(exc).__name__}: {exc}")
            finally:
                with self._wake:
                    self._drawing = False
                    self._wake.notify_all()

    def _draw(self, parts: set[Part]) -> None:
        """Draw the requested parts, cheapest and most looked-at first (status, lists, camera), the
        heavy ones last (cloud). The arm is throttled to ROBOT_DRAW_PERIOD_S: a joint event that
        comes sooner waits (later ones fold into it), or is put back while the rest is drawn."""
        if "all" in parts:
            parts = set(ALL_PARTS)
        if "robot" in parts:
            wait = self._last_robot_draw + ROBOT_DRAW_PERIOD_S - time.monotonic()
            if wait > 0 and parts == {"robot"}:
                time.sleep(wait)  # later joint events fold into this draw
            elif wait > 0:
                parts.discard("robot")
                self.request_redraw({"robot"})
        timed = self._timed
        with timed("snapshot"):
            snapshot = self.session.snapshot()
        if "status" in parts:
            with timed("status"):
                self._draw_status(snapshot)
        if "query" in parts:
            with timed("query"):
                self.query_panel.draw(snapshot)
        if "lists" in parts:
            with timed("lists"):
                self.camera_panel.draw_list(snapshot)
                self.grasp_panel.draw(snapshot)
        elif "grasp" in parts:
            with timed("grasp"):
                self.grasp_panel.draw_details(snapshot)
        if "camera" in parts:
            with timed("camera"):
                self._draw_camera(snapshot)
        if "view" in parts:
            with timed("view"):
                self.view_panel.draw(self._cloud_colours, self._show_refused, snapshot)
        if "episodes" in parts:
            with timed("episodes"):
                self.episodes_panel.draw(snapshot)
                self.scene_panel.draw(snapshot)
        if "motion" in parts:
            with timed("motion"):
                self._draw_motion(snapshot)
        if "fixtures" in parts:
            with timed("fixtures"):
                self.scene_view.draw_fixtures(snapshot)
                self.scene_panel.draw(snapshot)
        if "objects" in parts:
            with timed("objects"):
                self.scene_view.draw_objects(snapshot)
        if "grasps" in parts:
            with timed("grasps"):
                self.scene_view.draw_grasps(snapshot, self._show_refused)
        elif "grasp" in parts and snapshot.selected_grasp_index is not None:
            with timed("grasp"):
                self.scene_view.draw_grasp(snapshot, snapshot.selected_grasp_index)
        if "gizmo" in parts:
            with timed("gizmo"):
                self.scene_view.draw_gizmo(snapshot)
        if "robot" in parts:
            with timed("robot"):
                self._last_robot_draw = time.monotonic()
                self.scene_view.draw_robot(snapshot.joint_positions)
                if snapshot.busy == "execute":
                    self.status_panel.draw(snapshot, self.progress(snapshot))
        if "cloud" in parts:
            with timed("cloud"):
                self.scene_view.draw_cloud(snapshot, self._cloud_colours, sparse=snapshot.busy == "execute")

    @contextlib.contextmanager
    def _timed(self, part: str) -> Iterator[None]:
        started = time.perf_counter()
        try:
            yield
        finally:
            self._draw_stats.add(part, time.perf_counter() - started)

    def draw_stats(self, reset: bool = False) -> dict[str, dict[str, float]]:
        """How long each part of the drawing took since start (or the last reset): count, total,
        mean and max seconds (the benchmark reports where the drawing thread's time goes)."""
        return self._draw_stats.summary(reset=reset)

    def _draw_camera(self, snapshot: SessionSnapshot) -> None:
        key = camera_key(snapshot)
        annotated = None
        if key != self._camera_key:
            self._camera_key = key
            annotated = annotate_camera_image(snapshot)
            camera = snapshot.camera
            # Live frames go to the camera panel only: a new texture on the 3D image plane makes the
            # browser re-render the whole 3D view for each one, which (software WebGL) is what keeps
            # the page's main thread from answering clicks during a pick. The plane gets the next
            # still frame.
            if camera is None or not camera.live:
                self.scene_view.draw_camera(snapshot, annotated)
        self.camera_panel.draw(snapshot, annotated)

    def _draw_motion(self, snapshot: SessionSnapshot) -> None:
        """The Motion panel and the ghost arm, at the preview's time on screen (a new preview starts
        at its focus: where a refused motion goes wrong, or where the fingers close)."""
        preview = snapshot.motion
        with self._motion_lock:
            if preview is not self._motion_shown:
                self._motion_shown = preview
                self._motion_time = preview.focus_time_s if preview is not None else 0.0
            time_s, playing = self._motion_time, self._playing
        self.motion_panel.draw(snapshot, time_s, playing)
        self.scene_view.draw_ghost(preview, time_s, visible=snapshot.busy != "execute")

    def _draw_status(self, snapshot: SessionSnapshot) -> None:
        self.status_panel.draw(snapshot, self.progress(snapshot))
        self.query_panel.draw_busy(snapshot)
        self.execute_panel.draw(snapshot)

    def close(self) -> None:
        self._unsubscribe()
        self._worker.shutdown(wait=True, cancel_futures=True)
        with self._wake:
            self._closed = True
            self._wake.notify_all()
        self._drawer.join(timeout=10)


def serve(
    session: Session,
    host: str = "127.0.0.1",
    port: int = 8080,
    verbose: bool = True,
    *,
    warm: bool = True,
    pick_speed: float | None = DEFAULT_PICK_SPEED,
) -> tuple[viser.ViserServer, ConsoleGui]:
    """Start a viser server bound to ``host:port`` and attach the GUI to the session. warm: warm the
    models up in the background at once (``Session.warm_up``), so the first Detect is not slower.
    pick_speed: how fast picks run, so the operator can watch them (None: as fast as possible;
    the Execute panel changes it)."""
    server = viser.ViserServer(host=host, port=port, verbose=verbose)
    gui = ConsoleGui(session, server)
    if pick_speed != session.snapshot().pick_speed:
        session.set_pick_speed(pick_speed)
    if warm:
        gui.warm_up()
    return server, gui
