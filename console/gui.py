"""The viser GUI: a thin layer over :class:`console.session.Session`.

Features:
- Query box with history, several queries at once (separated by ';'), Detect, a threshold slider,
  the parsed query shown (target phrase, relations).
- The camera image with masks, boxes, labels and scores drawn, in the panel and on the camera
  frustum in 3D; clicking a detection on the 3D camera image, its 3D box, or the list selects it.
- 3D: the scene point cloud coloured by segment, each detection's 3D box (the selected one
  highlighted), the Panda drawn from its URDF and moving with the simulated joints, the tray, the
  camera frustum.
- Grasp candidates as gripper glyphs coloured by score (red when refused); the selected grasp's
  score parts; a transform gizmo on it, re-scored live while dragging (green valid, red refused with
  the reason), like MoveIt's IK-validity colouring.
- Execute / Stop with a progress bar per phase, New scene (seeded or random), Reset, a status line
  and the last episodes' outcomes.

Every button hands its work to a worker thread, so the GUI never freezes; the session publishes
events and the GUI redraws from them. All browser tabs share one session, so they see one state.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import numpy.typing as npt
import viser

from console.session import Session, SessionError, SessionEvent
from manipulation import PICK_PHASES, GraspCandidate, PandaGripper
from core.geometry import (
    matrix_to_quat_xyzw,
    pose_matrix,
    quat_xyzw_to_matrix,
    transform_points,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)

NO_ITEMS = "(none)"
IMAGE_PLANE_DEPTH_M = 0.15
"""How far in front of the camera the annotated image is drawn in 3D (clickable)."""
MAX_DISPLAY_POINTS = 40_000
"""The 3D view's scene cloud is thinned to at most this many points (a full frame is ~250k)."""
GIZMO_SCALE_M = 0.12
"""Length of the grasp gizmo's arrows (metres): about a gripper's size."""


def pose_from_viser(position: npt.ArrayLike, wxyz: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return pose_matrix(position, quat_xyzw_to_matrix(wxyz_to_xyzw(wxyz)))


def pixel_from_click(
    cam_to_world: npt.NDArray[np.float64],
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    ray_origin: npt.ArrayLike,
    ray_direction: npt.ArrayLike,
    plane_depth: float = IMAGE_PLANE_DEPTH_M,
) -> tuple[float, float] | None:
    """Where a click ray meets the image drawn at ``plane_depth`` in front of the camera, as a pixel.

    Pure projection geometry, so it does not depend on how the viewer draws the image.
    """
    world_to_cam = np.linalg.inv(cam_to_world)
    origin = transform_points(world_to_cam, ray_origin)[0]
    direction = world_to_cam[:3, :3] @ np.asarray(ray_direction, dtype=np.float64)
    if abs(direction[2]) < 1e-9:
        return None
    t = (plane_depth - origin[2]) / direction[2]
    if t <= 0:
        return None
    hit = origin + t * direction
    return float(fx * hit[0] / hit[2] + cx), float(fy * hit[1] / hit[2] + cy)


def segment_color(segment_id: int) -> tuple[int, int, int]:
    """A stable, distinct colour per segment id; gray for the background (-1)."""
    if segment_id < 0:
        return (150, 150, 150)
    hue = (segment_id * 47) % 180
    hsv = np.array([[[hue, 200, 230]]], dtype=np.uint8)
    r, g, b = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0]
    return int(r), int(g), int(b)


def score_color(candidate: GraspCandidate) -> tuple[int, int, int]:
    if not candidate.valid:
        return (220, 40, 40)
    s = float(np.clip(candidate.score, 0.0, 1.0))
    return (int(255 * (1 - s)), int(120 + 135 * s), 60)


def draw_detections(session: Session) -> npt.NDArray[np.uint8]:
    """The camera image with every detection's mask tinted, its box drawn and its score written."""
    if session.frame is None:
        return np.zeros((480, 640, 3), np.uint8)
    image = session.frame.rgb.copy()
    result = session.result
    if result is None:
        return image
    selected = session.selected_detection
    for rank, detection in enumerate(result.detections):
        color = segment_color(detection.proposal.proposal_id)
        mask = detection.proposal.mask
        image[mask] = (0.55 * image[mask] + 0.45 * np.array(color)).astype(np.uint8)
        x0, y0, x1, y1 = detection.proposal.box_xyxy
        thickness = 3 if detection is selected else 1
        cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), color, thickness)
        label = f"#{rank} {detection.score:.2f}"
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3)
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1)
    return image


class ConsoleGui:
    """Binds one viser server to one session."""

    def __init__(self, session: Session, server: viser.ViserServer) -> None:
        self.session = session
        self.server = server
        self.gripper = PandaGripper()
        self._worker = ThreadPoolExecutor(max_workers=2, thread_name_prefix="console-work")
        self._draw_lock = threading.Lock()
        self._grasp_handles: list[viser.SceneNodeHandle] = []
        self._object_handles: list[viser.SceneNodeHandle] = []
        self._suppress_dropdown = False
        self._gizmo: viser.TransformControlsHandle | None = None
        self._gizmo_pending: npt.NDArray[np.float64] | None = None
        self._gizmo_running = False
        self._gizmo_lock = threading.Lock()
        self._drag_from: npt.NDArray[np.float64] | None = None
        self._robot = self._load_robot()
        self._last_robot_draw = 0.0
        self._build_gui()
        self._unsubscribe = session.subscribe(self._on_event)
        self._redraw_all()

    # ---------------------------------------------------------------- layout
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large")
        gui.add_markdown("**Open-vocabulary pick console** — type what to pick, check the grasp, Execute.")
        self.query = gui.add_text("Query", "", hint="e.g. the red cube; several at once: red cube; blue ball")
        self.history_dropdown = gui.add_dropdown("History", [NO_ITEMS])
        self.detect_button = gui.add_button("Detect", icon=viser.Icon.SEARCH)
        self.threshold_slider = gui.add_slider(
            "Threshold", 0.0, 1.0, 0.01, round(self.session.threshold, 2),
            hint="calibrated score a detection must reach (applies at the next Detect)",
        )
        self.parse_md = gui.add_markdown("")
        self.status_md = gui.add_markdown("")
        self.progress = gui.add_progress_bar(0.0, visible=False)
        self.camera_image = gui.add_image(np.zeros((480, 640, 3), np.uint8), label="Camera", format="jpeg")
        self.detection_dropdown = gui.add_dropdown("Detection", [NO_ITEMS])
        self.grasp_dropdown = gui.add_dropdown("Grasp", [NO_ITEMS])
        self.grasp_md = gui.add_markdown("")
        self.execute_button = gui.add_button("Execute", color="green", icon=viser.Icon.PLAYER_PLAY)
        self.stop_button = gui.add_button("Stop", color="red", icon=viser.Icon.PLAYER_STOP)
        with gui.add_folder("Scene", expand_by_default=False):
            self.seed_number = gui.add_number("Seed", self.session.seed, min=0, step=1)
            self.new_scene_button = gui.add_button("New scene")
            self.random_scene_button = gui.add_button("Random scene")
            self.reset_button = gui.add_button("Reset scene")
        with gui.add_folder("Episodes", expand_by_default=False):
            self.episodes_md = gui.add_markdown("No episodes yet.")

        self.detect_button.on_click(lambda _: self._run(self._detect))
        self.threshold_slider.on_update(lambda _: self._run(lambda: self.session.set_threshold(float(self.threshold_slider.value))))
        self.detection_dropdown.on_update(lambda _: self._on_detection_dropdown())
        self.grasp_dropdown.on_update(lambda _: self._on_grasp_dropdown())
        self.execute_button.on_click(lambda _: self._run(self.session.execute))
        self.stop_button.on_click(lambda _: self.session.stop())
        self.new_scene_button.on_click(lambda _: self._run(lambda: self.session.new_scene(int(self.seed_number.value))))
        self.random_scene_button.on_click(lambda _: self._run(lambda: self.session.new_scene(None)))
        self.reset_button.on_click(lambda _: self._run(self.session.reset))
        self.history_dropdown.on_update(lambda _: self._on_history())
        self.server.scene.set_up_direction("+z")
        # Look at the table from behind-left of the camera, so arm, objects and tray are all in view.
        self.server.initial_camera.position = (1.3, -0.9, 1.0)
        self.server.initial_camera.look_at = (0.45, 0.0, 0.05)
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    def _load_robot(self) -> object | None:
        """The Panda drawn from its URDF; None (and a note in the status) if it cannot be loaded."""
        try:
            import yourdfpy
            from viser.extras import ViserUrdf

            from sim import panda_urdf_path

            path = panda_urdf_path()
            urdf = yourdfpy.URDF.load(
                str(path),
                filename_handler=lambda fname: str(path.parent / fname.replace("package://", "")),
                load_meshes=True,
                build_scene_graph=True,
            )
            return ViserUrdf(self.server, urdf, root_node_name="/world/robot")
        except Exception as exc:  # noqa: BLE001 - the console works without the robot drawing
            self.session.status = f"(robot model not drawn: {exc})"
            return None

    def _draw_robot(self, positions: npt.NDArray[np.float64] | None = None) -> None:
        if self._robot is None:
            return
        if positions is None:
            positions = self.session.cell.joint_positions()
        positions = np.asarray(positions, dtype=np.float64)
        # ViserUrdf actuates 7 arm joints + finger 1 (finger 2 mimics it); the sim reports 7 + 2.
        self._robot.update_cfg(np.concatenate([positions[:7], positions[7:8]]))

    # ---------------------------------------------------------------- actions
    def _run(self, work: Callable[[], object]) -> None:
        """Run a session command off the GUI thread; its errors are already shown as status."""

        def guarded() -> None:
            try:
                work()
            except SessionError:
                pass  # the session published the message
            except Exception as exc:  # noqa: BLE001 - any bug must reach the operator, not kill the worker
                self._set_status(f"Internal error: {type(exc).__name__}: {exc}", error=True)
                raise

        self._worker.submit(guarded)

    def _detect(self) -> None:
        self.session.detect(self.query.value)

    def _on_detection_dropdown(self) -> None:
        if self._suppress_dropdown or self.detection_dropdown.value == NO_ITEMS:
            return
        index = int(self.detection_dropdown.value.split(":")[0].lstrip("#"))
        if self.session.selected_detection is self._detection_at(index):
            return
        self._run(lambda: self.session.select_detection(index))

    def _on_history(self) -> None:
        if self._suppress_dropdown or self.history_dropdown.value == NO_ITEMS:
            return
        self.query.value = self.history_dropdown.value

    def _on_image_click(self, event: viser.SceneNodePointerEvent) -> None:
        frame = self.session.frame
        if frame is None:
            return
        k = frame.intrinsics
        pixel = pixel_from_click(frame.cam_to_world, k.fx, k.fy, k.cx, k.cy, event.ray_origin, event.ray_direction)
        if pixel is None:
            return
        u, v = pixel
        self._run(lambda: self.session.select_detection_at_pixel(u, v))

    def _on_box_click(self, index: int) -> None:
        self._run(lambda: self.session.select_detection(index))

    # ---------------------------------------------------------------- gizmo
    def _on_gizmo_event(self, event: viser.TransformControlsEvent) -> None:
        if event.phase == "start":
            self._on_gizmo_drag_start()
        self._on_gizmo_update()
        if event.phase == "end":
            self._on_gizmo_drag_end()

    def _on_gizmo_drag_start(self) -> None:
        grasp = self.session.selected_grasp
        self._drag_from = None if grasp is None else grasp.pose.copy()

    def _on_gizmo_update(self) -> None:
        gizmo = self._gizmo
        if gizmo is None:
            return
        pose = pose_from_viser(gizmo.position, gizmo.wxyz)
        with self._gizmo_lock:
            self._gizmo_pending = pose
            if self._gizmo_running:
                return  # the running job picks the newest pose up: latest wins, nothing queues
            self._gizmo_running = True
        self._worker.submit(self._rescore_loop)

    def _rescore_loop(self) -> None:
        while True:
            with self._gizmo_lock:
                pose, self._gizmo_pending = self._gizmo_pending, None
                if pose is None:
                    self._gizmo_running = False
                    return
            try:
                self.session.adjust_grasp(pose, log=False)
            except SessionError:
                continue  # Session._fail has already put the reason in the status line

    def _on_gizmo_drag_end(self) -> None:
        def finish() -> None:
            grasp = self.session.selected_grasp
            if grasp is not None and self._drag_from is not None:
                self.session.log_adjustment(self._drag_from, grasp)
            self._drag_from = None

        self._worker.submit(finish)

    def _draw_gizmo(self) -> None:
        grasp = self.session.selected_grasp
        if grasp is None:
            if self._gizmo is not None:
                self._gizmo.remove()
                self._gizmo = None
            return
        wxyz = xyzw_to_wxyz(matrix_to_quat_xyzw(grasp.pose[:3, :3]))
        if self._gizmo is None:
            self._gizmo = self.server.scene.add_transform_controls(
                "/world/grasps/gizmo", scale=GIZMO_SCALE_M, line_width=2.0, depth_test=False,
                position=grasp.position, wxyz=wxyz,
            )
            self._gizmo.on_update(self._on_gizmo_event)
        elif self._drag_from is None:  # don't fight the operator's hand while dragging
            self._gizmo.position = grasp.position
            self._gizmo.wxyz = wxyz

    def _on_grasp_dropdown(self) -> None:
        if self._suppress_dropdown or self.grasp_dropdown.value == NO_ITEMS:
            return
        index = int(self.grasp_dropdown.value.split(":")[0].lstrip("#"))
        self._run(lambda: self.session.select_grasp(index))

    def _detection_at(self, index: int) -> object:
        result = self.session.result
        if result is None or index >= len(result.detections):
            return None
        return result.detections[index]

    # ---------------------------------------------------------------- events
    def _on_event(self, event: SessionEvent) -> None:
        if event.kind == "joints":
            now = time.monotonic()
            if now - self._last_robot_draw > 0.1:  # ~10 Hz is smooth enough and keeps the socket light
                self._last_robot_draw = now
                self._draw_robot(event.payload.get("positions"))  # type: ignore[arg-type]
            return
        if event.kind == "phase":
            phase = str(event.payload.get("phase", ""))
            if phase in PICK_PHASES:
                self.progress.visible = True
                self.progress.value = 100.0 * (PICK_PHASES.index(phase) + 0.5) / len(PICK_PHASES)
            self._set_status(event.message)
            return
        if event.kind in ("busy", "idle"):
            busy = self.session.busy
            self.detect_button.disabled = busy is not None
            self.execute_button.disabled = busy is not None
            if busy == "execute":
                self.progress.visible = True
                self.progress.value = 0.0
            elif busy is None:
                self.progress.visible = False
            if event.message:
                self._set_status(event.message)
            return
        if event.kind == "error":
            self._set_status(event.message, error=True)
            return
        if event.kind == "adjusted":
            index = int(event.payload.get("grasp", -1))  # type: ignore[call-overload]
            with self._draw_lock:
                self._draw_grasp(index)
                self.grasp_md.content = self._grasp_details(self.session.selected_grasp)
            self._set_status(event.message, error=not bool(event.payload.get("valid", True)))
            return
        self._redraw_all()
        if event.message:
            self._set_status(event.message)

    def _set_status(self, message: str, error: bool = False) -> None:
        prefix = "**Error:** " if error else "**Status:** "
        self.status_md.content = prefix + message

    # ---------------------------------------------------------------- drawing
    def _redraw_all(self) -> None:
        with self._draw_lock:
            session = self.session
            annotated = draw_detections(session)
            self.camera_image.image = annotated
            self._draw_cloud(annotated)
            self._draw_lists()
            self._draw_objects()
            self._draw_grasps()
            self._draw_episodes()
            self._draw_robot()
            self._draw_gizmo()
            result = session.result
            if result is not None:
                notes = "; ".join(result.relation_notes)
                self.parse_md.content = f"Parsed — {result.parse.describe()} | threshold {result.threshold:.2f}" + (
                    f" | {notes}" if notes else ""
                )
            else:
                self.parse_md.content = ""
            if not self.status_md.content:
                self._set_status(session.status)

    def _draw_cloud(self, annotated: npt.NDArray[np.uint8]) -> None:
        session = self.session
        points, segments = session.scene_cloud()
        colors = np.array([segment_color(int(s)) for s in range(-1, int(segments.max(initial=-1)) + 1)], np.uint8)
        point_colors = colors[segments + 1] if len(points) else np.zeros((0, 3), np.uint8)
        if len(points) > MAX_DISPLAY_POINTS:  # every k-th point: enough to see, light to send and draw
            step = -(-len(points) // MAX_DISPLAY_POINTS)
            points, point_colors = points[::step], point_colors[::step]
        self.server.scene.add_point_cloud(
            "/world/scene/cloud", points.astype(np.float32), point_colors, point_size=0.004, point_shape="circle"
        )
        tray = session.cell.tray_center
        extents = session.cell.tray_inner_extents
        self.server.scene.add_box(
            "/world/tray", color=(90, 90, 200), dimensions=(extents[0], extents[1], 0.06),
            wireframe=True, position=(tray[0], tray[1], tray[2] + 0.03),
        )
        frame = session.frame
        if frame is not None:
            k = frame.intrinsics
            fov = 2 * np.arctan2(k.height / 2, k.fy)
            self.server.scene.add_camera_frustum(
                "/world/camera",
                fov=float(fov),
                aspect=k.width / k.height,
                scale=IMAGE_PLANE_DEPTH_M,
                wxyz=xyzw_to_wxyz(matrix_to_quat_xyzw(frame.cam_to_world[:3, :3])),
                position=frame.cam_to_world[:3, 3],
            )
            # The annotated image, drawn where the camera sees it: a click on it selects the
            # detection under the click (pixel_from_click).
            image = self.server.scene.add_image(
                "/world/camera/image",
                annotated[::2, ::2].copy(),
                render_width=IMAGE_PLANE_DEPTH_M * k.width / k.fx,
                render_height=IMAGE_PLANE_DEPTH_M * k.height / k.fy,
                format="jpeg",
                position=(0.0, 0.0, IMAGE_PLANE_DEPTH_M),
            )
            image.on_click(self._on_image_click)

    def _draw_lists(self) -> None:
        session = self.session
        self._suppress_dropdown = True
        try:
            history = list(session.query_history)
            self.history_dropdown.options = [NO_ITEMS, *history] if history else [NO_ITEMS]
            self.history_dropdown.value = NO_ITEMS
            result = session.result
            if result is not None and result.detections:
                options = [f"#{i}: {d.query} score {d.score:.2f}" for i, d in enumerate(result.detections)]
                self.detection_dropdown.options = options
                sel = session.selected_detection
                index = next((i for i, d in enumerate(result.detections) if d is sel), 0)
                self.detection_dropdown.value = options[index]
            else:
                self.detection_dropdown.options = [NO_ITEMS]
                self.detection_dropdown.value = NO_ITEMS
            if session.grasps:
                options = [NO_ITEMS] + [
                    f"#{i}: {g.approach} {'ok' if g.valid else 'refused'} score {g.score:.2f}"
                    for i, g in enumerate(session.grasps)
                ]
                self.grasp_dropdown.options = options
                sel_grasp = session.selected_grasp
                index = next((i for i, g in enumerate(session.grasps) if g is sel_grasp), None)
                self.grasp_dropdown.value = options[index + 1] if index is not None else NO_ITEMS
                self.grasp_md.content = self._grasp_details(sel_grasp)
            else:
                self.grasp_dropdown.options = [NO_ITEMS]
                self.grasp_dropdown.value = NO_ITEMS
                self.grasp_md.content = ""
        finally:
            self._suppress_dropdown = False

    @staticmethod
    def _grasp_details(grasp: GraspCandidate | None) -> str:
        if grasp is None:
            return "Select a grasp to see its score parts."
        parts = " · ".join(f"{name} {value:.2f}" for name, value in grasp.score_parts.items())
        state = "valid" if grasp.valid else f"refused: {grasp.refusal}"
        return f"Score {grasp.score:.2f} ({state}) — {parts}"

    def _draw_objects(self) -> None:
        for handle in self._object_handles:
            handle.remove()
        self._object_handles = []
        result = self.session.result
        if result is None:
            return
        selected = self.session.selected_detection
        for index, detection in enumerate(result.detections):
            p = detection.proposal
            is_selected = detection is selected
            handle = self.server.scene.add_box(
                f"/world/objects/{p.proposal_id}/box",
                color=(255, 255, 255) if is_selected else segment_color(p.proposal_id),
                dimensions=tuple(float(v) + (0.01 if is_selected else 0.0) for v in p.extents),
                wireframe=not is_selected,
                opacity=0.35 if is_selected else None,
                wxyz=xyzw_to_wxyz(matrix_to_quat_xyzw(p.rotation)),
                position=p.center,
            )
            handle.on_click(lambda _, i=index: self._on_box_click(i))
            self._object_handles.append(handle)

    def _draw_grasps(self) -> None:
        for handle in self._grasp_handles:
            handle.remove()
        self._grasp_handles = []
        for index in range(len(self.session.grasps)):
            self._grasp_handles.append(self._grasp_glyph(index))

    def _grasp_glyph(self, index: int) -> viser.SceneNodeHandle:
        session = self.session
        grasp = session.grasps[index]
        segments = self.gripper.glyph_lines(grasp.pose, grasp.width)
        selected = grasp is session.selected_grasp
        return self.server.scene.add_line_segments(
            f"/world/grasps/{index}",
            points=np.asarray(segments, np.float32),
            colors=score_color(grasp),
            thickness=4.0 if selected else 1.5,
            thickness_units="screen",
        )

    def _draw_grasp(self, index: int) -> None:
        """Redraw one glyph (the one being dragged); viser replaces a node added under the same name."""
        if 0 <= index < len(self.session.grasps) and index < len(self._grasp_handles):
            self._grasp_handles[index] = self._grasp_glyph(index)

    def _draw_episodes(self) -> None:
        episodes = self.session.episodes[-10:]
        if not episodes:
            self.episodes_md.content = "No episodes yet."
            return
        rows = ["| # | query | outcome |", "|---|---|---|"]
        for ep in reversed(episodes):
            outcome = "success" if ep.outcome.success else f"failed ({ep.outcome.failed_phase})"
            rows.append(f"| {ep.episode} | {ep.query} | {outcome} |")
        self.episodes_md.content = "\n".join(rows)

    def close(self) -> None:
        self._unsubscribe()
        self._worker.shutdown(wait=True, cancel_futures=True)


def serve(session: Session, host: str = "127.0.0.1", port: int = 8080, verbose: bool = True) -> tuple[viser.ViserServer, ConsoleGui]:
    """Start a viser server bound to ``host:port`` and attach the GUI to the session."""
    server = viser.ViserServer(host=host, port=port, verbose=verbose)
    return server, ConsoleGui(session, server)
