"""The viser GUI: a thin layer over :class:`console.session.Session`.

Features:
- Query box with history, several queries at once (separated by ';'), Detect, a threshold slider,
  the parsed query shown (target phrase, relations).
- The camera image with masks, boxes, labels and scores drawn, in the panel and on the camera
  frustum in 3D; clicking a detection on the 3D camera image, its 3D box, or the list selects it.
- 3D: the scene point cloud coloured by segment, each detection's 3D box (the selected one
  highlighted), the arm drawn from its URDF and moving with the cell's joints, the tray, the
  camera frustum.
- Grasp candidates as gripper glyphs coloured by score (red when refused); the selected grasp's
  score parts; a transform gizmo on it, re-scored live while dragging (green valid, red refused with
  the reason), like MoveIt's IK-validity colouring.
- Execute / Stop with a progress bar per phase, New scene (seeded or random), Reset, a status line
  and the last episodes' outcomes.

How it runs: every button hands its command to a worker thread, so the GUI never freezes. The
session publishes typed events (:mod:`console.events`); the GUI's handler only notes what needs
redrawing, and one drawing thread redraws that from the latest ``Session.snapshot()`` (several
events in a row cost one redraw). The GUI uses nothing of the session but its snapshot, its
commands and its events: it never reaches into the work cell. All browser tabs share one session,
so they see one state.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import numpy as np
import numpy.typing as npt
import viser

from console.events import SessionEvent
from console.gui.panels import (
    CameraPanel,
    EpisodesPanel,
    ExecutePanel,
    GraspPanel,
    QueryPanel,
    ScenePanel,
    StatusPanel,
)
from console.gui.scene_view import DragPhase, SceneView, annotate_camera_image
from console.session import Session, SessionError
from console.snapshot import SessionSnapshot

Part = Literal["all", "status", "grasp", "robot"]
"""What a redraw covers: everything; the status line, progress and buttons; the selected grasp's
glyph and details (while it is dragged); the arm's joints."""
ROBOT_DRAW_PERIOD_S = 0.1
"""The arm is redrawn at most this often during a pick: smooth enough, and light on the socket."""


def parts_for(event: SessionEvent) -> set[Part]:
    """What an event makes stale on screen."""
    if event.kind == "joints":
        return {"robot"}
    if event.kind in ("busy", "idle", "status", "refused", "phase"):
        return {"status"}
    if event.kind == "adjusted":
        return {"grasp", "status"}
    return {"all"}


class ConsoleGui:
    """Binds one viser server to one session.

    The public methods are the operator's commands (what the panels call); each returns at once
    and runs on a worker thread.
    """

    def __init__(self, session: Session, server: viser.ViserServer) -> None:
        self.session = session
        self.server = server
        self._worker = ThreadPoolExecutor(max_workers=2, thread_name_prefix="console-work")
        self._gizmo_lock = threading.Lock()
        self._gizmo_pending: npt.NDArray[np.float64] | None = None
        self._gizmo_finish: npt.NDArray[np.float64] | None = None
        self._gizmo_running = False
        self._drag_from: npt.NDArray[np.float64] | None = None

        snapshot = session.snapshot()
        gui = server.gui
        gui.configure_theme(control_width="large")
        gui.add_markdown("**Open-vocabulary pick console** — type what to pick, check the grasp, Execute.")
        self.query_panel = QueryPanel(gui, self, snapshot)
        self.status_panel = StatusPanel(gui)
        self.camera_panel = CameraPanel(gui, self)
        self.grasp_panel = GraspPanel(gui, self)
        self.execute_panel = ExecutePanel(gui, self)
        self.scene_panel = ScenePanel(gui, self, snapshot)
        self.episodes_panel = EpisodesPanel(gui)
        self.scene_view = SceneView(
            server, on_select_detection=self.select_detection, on_pixel=self.select_at_pixel, on_gizmo=self._on_gizmo
        )
        problem = self.scene_view.load_robot(snapshot.robot_description)
        if problem is not None:
            self.scene_panel.show_note(f"({problem})")

        self._pending: set[Part] = {"all"}
        self._drawing = False
        self._closed = False
        self._last_robot_draw = 0.0
        self._wake = threading.Condition()
        self._drawer = threading.Thread(target=self._draw_loop, name="console-draw", daemon=True)
        self._drawer.start()
        self._unsubscribe = session.subscribe(self._on_event)

    # ---------------------------------------------------------------- commands
    def _run(self, work: Callable[[], object]) -> None:
        """Run a session command off the GUI thread; its refusals are already in the status."""

        def guarded() -> None:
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

    def stop(self) -> None:
        self.session.stop()

    def new_scene(self, seed: int | None) -> None:
        self._run(lambda: self.session.new_scene(seed))

    def reset(self) -> None:
        self._run(self.session.reset)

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
        self._worker.submit(self._gizmo_loop)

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
        self.request_redraw(parts_for(event))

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
        if parts == {"robot"}:
            wait = self._last_robot_draw + ROBOT_DRAW_PERIOD_S - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # later joint events fold into this draw
        snapshot = self.session.snapshot()
        if "all" in parts:
            self._draw_all(snapshot)
            return
        if "grasp" in parts and snapshot.selected_grasp_index is not None:
            self.scene_view.draw_grasp(snapshot, snapshot.selected_grasp_index)
            self.grasp_panel.draw_details(snapshot)
        if "status" in parts:
            self._draw_status(snapshot)
        if "robot" in parts:
            self._last_robot_draw = time.monotonic()
            self.scene_view.draw_robot(snapshot.joint_positions)

    def _draw_status(self, snapshot: SessionSnapshot) -> None:
        self.status_panel.draw(snapshot)
        self.query_panel.draw_busy(snapshot)
        self.execute_panel.draw(snapshot)

    def _draw_all(self, snapshot: SessionSnapshot) -> None:
        annotated = annotate_camera_image(snapshot)
        self.query_panel.draw(snapshot)
        self.camera_panel.draw(snapshot, annotated)
        self.grasp_panel.draw(snapshot)
        self.scene_panel.draw(snapshot)
        self.episodes_panel.draw(snapshot)
        self.scene_view.draw(snapshot, annotated)
        self._last_robot_draw = time.monotonic()
        self._draw_status(snapshot)

    def close(self) -> None:
        self._unsubscribe()
        self._worker.shutdown(wait=True, cancel_futures=True)
        with self._wake:
            self._closed = True
            self._wake.notify_all()
        self._drawer.join(timeout=10)


def serve(
    session: Session, host: str = "127.0.0.1", port: int = 8080, verbose: bool = True
) -> tuple[viser.ViserServer, ConsoleGui]:
    """Start a viser server bound to ``host:port`` and attach the GUI to the session."""
    server = viser.ViserServer(host=host, port=port, verbose=verbose)
    return server, ConsoleGui(session, server)
