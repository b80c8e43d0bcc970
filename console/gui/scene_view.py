"""The console's 3D scene: point cloud, detection boxes, grasp glyphs and gizmo, the robot, tray, camera.

Drawn from a :class:`console.snapshot.SessionSnapshot`; the operator's clicks and drags go out
through the callbacks the view is given. Colours come from :mod:`core.palette`, the same as the
recording's.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt
import viser
from viser.extras import ViserUrdf

from console.snapshot import CameraView, SessionSnapshot
from core.geometry import (
    matrix_to_quat_xyzw,
    pose_matrix,
    quat_xyzw_to_matrix,
    transform_points,
    wxyz_to_xyzw,
    xyzw_to_wxyz,
)
from core.grasp import GraspCandidate
from core.palette import (
    SELECTED_OBJECT_COLOUR,
    TRAY_COLOUR,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from manipulation import PandaGripper

IMAGE_PLANE_DEPTH_M = 0.15
"""How far in front of the camera the annotated image is drawn in 3D (clickable)."""
MAX_DISPLAY_POINTS = 40_000
"""The 3D view's scene cloud is thinned to at most this many points (a full frame has many more)."""
GIZMO_SCALE_M = 0.12
"""Length of the grasp gizmo's arrows (metres): about a gripper's size."""
ARM_JOINTS = 7
"""The Panda's arm joints; the cell reports them, then the two fingers."""

DragPhase = Literal["start", "update", "end"]
GizmoCallback = Callable[[DragPhase, npt.NDArray[np.float64]], None]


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


def annotate_camera_image(snapshot: SessionSnapshot) -> npt.NDArray[np.uint8]:
    """The camera image with every detection's mask tinted, its box drawn and its score written."""
    if snapshot.camera is None:
        return np.zeros((480, 640, 3), np.uint8)
    image = snapshot.camera.rgb.copy()
    for rank, detection in enumerate(snapshot.detections):
        colour = colour_for_object(detection.proposal.proposal_id)
        mask = detection.proposal.mask
        image[mask] = (0.55 * image[mask] + 0.45 * np.array(colour)).astype(np.uint8)
        x0, y0, x1, y1 = detection.proposal.box_xyxy
        thickness = 3 if rank == snapshot.selected_detection_index else 1
        cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), colour, thickness)
        label = f"#{rank} {detection.score:.2f}"
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3)
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
    return image


def _wxyz(rotation: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return xyzw_to_wxyz(matrix_to_quat_xyzw(rotation))


class SceneView:
    """The 3D scene of one viser server, redrawn from snapshots.

    on_select_detection(index): a detection's box was clicked. on_pixel(u, v): the camera image
    drawn in 3D was clicked at that image pixel. on_gizmo(phase, pose): the grasp gizmo was grabbed
    ("start"), moved ("update") or let go ("end"), at that 4x4 world pose.
    """

    def __init__(
        self,
        server: viser.ViserServer,
        *,
        on_select_detection: Callable[[int], None],
        on_pixel: Callable[[float, float], None],
        on_gizmo: GizmoCallback,
    ) -> None:
        self.server = server
        self.scene = server.scene
        self.gripper = PandaGripper()
        self._on_select_detection = on_select_detection
        self._on_pixel = on_pixel
        self._on_gizmo = on_gizmo
        self.cloud_handle: viser.PointCloudHandle | None = None
        self.grasp_handles: list[viser.LineSegmentsHandle] = []
        self.object_handles: list[viser.BoxHandle] = []
        self._gizmo: viser.TransformControlsHandle | None = None
        self._dragging = False
        self._camera: CameraView | None = None
        self._robot: ViserUrdf | None = None

        self.scene.set_up_direction("+z")
        # Look at the table from behind-left of the camera, so arm, objects and tray are all in view.
        server.initial_camera.position = (1.3, -0.9, 1.0)
        server.initial_camera.look_at = (0.45, 0.0, 0.05)
        server.initial_camera.up = (0.0, 0.0, 1.0)

    # ---------------------------------------------------------------- robot
    def load_robot(self, urdf_path: Path) -> str | None:
        """Draw the arm from its URDF; returns why it cannot be drawn (None when it is)."""
        try:
            import yourdfpy

            urdf = yourdfpy.URDF.load(
                str(urdf_path),
                filename_handler=lambda fname: str(urdf_path.parent / fname.replace("package://", "")),
                load_meshes=True,
                build_scene_graph=True,
            )
            self._robot = ViserUrdf(self.server, urdf, root_node_name="/world/robot")
        except Exception as exc:  # the console works without the robot drawing
            return f"robot model not drawn: {exc}"
        return None

    def draw_robot(self, positions: npt.NDArray[np.float64]) -> None:
        if self._robot is None or len(positions) <= ARM_JOINTS:
            return
        # ViserUrdf actuates the arm joints + finger 1 (finger 2 mimics it); the cell reports both fingers.
        self._robot.update_cfg(np.asarray(positions[: ARM_JOINTS + 1], dtype=np.float64))

    # ---------------------------------------------------------------- whole scene
    def draw(self, snapshot: SessionSnapshot, annotated: npt.NDArray[np.uint8]) -> None:
        self._draw_cloud(snapshot)
        self._draw_regions(snapshot)
        self._draw_camera(snapshot, annotated)
        self._draw_objects(snapshot)
        self._draw_grasps(snapshot)
        self.draw_robot(snapshot.joint_positions)
        self._draw_gizmo(snapshot)

    def _draw_cloud(self, snapshot: SessionSnapshot) -> None:
        points, segments = snapshot.scene_points, snapshot.scene_segments
        colours = colours_for_objects(segments) if len(points) else np.zeros((0, 3), np.uint8)
        if len(points) > MAX_DISPLAY_POINTS:  # every k-th point: enough to see, light to send and draw
            step = -(-len(points) // MAX_DISPLAY_POINTS)
            points, colours = points[::step], colours[::step]
        self.cloud_handle = self.scene.add_point_cloud(
            "/world/scene/cloud", points.astype(np.float32), colours, point_size=0.004, point_shape="circle"
        )

    def _draw_regions(self, snapshot: SessionSnapshot) -> None:
        for name, (lo, hi) in snapshot.regions.items():
            lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
            self.scene.add_box(
                f"/world/regions/{name}",
                color=TRAY_COLOUR,
                dimensions=hi_a - lo_a,
                wireframe=True,
                position=(lo_a + hi_a) / 2.0,
            )

    def _draw_camera(self, snapshot: SessionSnapshot, annotated: npt.NDArray[np.uint8]) -> None:
        camera = snapshot.camera
        self._camera = camera
        if camera is None:
            return
        k = camera.intrinsics
        fov = 2 * np.arctan2(k.height / 2, k.fy)
        self.scene.add_camera_frustum(
            "/world/camera",
            fov=float(fov),
            aspect=k.width / k.height,
            scale=IMAGE_PLANE_DEPTH_M,
            wxyz=_wxyz(camera.cam_to_world[:3, :3]),
            position=camera.cam_to_world[:3, 3],
        )
        # The annotated image, drawn where the camera sees it: a click on it selects the detection
        # under the click (pixel_from_click).
        image = self.scene.add_image(
            "/world/camera/image",
            annotated[::2, ::2].copy(),
            render_width=IMAGE_PLANE_DEPTH_M * k.width / k.fx,
            render_height=IMAGE_PLANE_DEPTH_M * k.height / k.fy,
            format="jpeg",
            position=(0.0, 0.0, IMAGE_PLANE_DEPTH_M),
        )
        image.on_click(self._on_image_click)

    def _on_image_click(self, event: viser.SceneNodePointerEvent) -> None:
        camera = self._camera
        if camera is None:
            return
        k = camera.intrinsics
        pixel = pixel_from_click(camera.cam_to_world, k.fx, k.fy, k.cx, k.cy, event.ray_origin, event.ray_direction)
        if pixel is not None:
            self._on_pixel(*pixel)

    def _draw_objects(self, snapshot: SessionSnapshot) -> None:
        for handle in self.object_handles:
            handle.remove()
        self.object_handles = []
        for index, detection in enumerate(snapshot.detections):
            p = detection.proposal
            selected = index == snapshot.selected_detection_index
            extents = np.asarray(p.extents, dtype=np.float64) + (0.01 if selected else 0.0)
            handle = self.scene.add_box(
                f"/world/objects/{p.proposal_id}/box",
                color=SELECTED_OBJECT_COLOUR if selected else colour_for_object(p.proposal_id),
                dimensions=extents,
                wireframe=not selected,
                opacity=0.35 if selected else None,
                wxyz=_wxyz(p.rotation),
                position=p.center,
            )
            handle.on_click(lambda _, i=index: self._on_select_detection(i))
            self.object_handles.append(handle)

    # ---------------------------------------------------------------- grasps
    def _draw_grasps(self, snapshot: SessionSnapshot) -> None:
        for handle in self.grasp_handles:
            handle.remove()
        self.grasp_handles = [self._grasp_glyph(snapshot, i) for i in range(len(snapshot.grasps))]

    def _grasp_glyph(self, snapshot: SessionSnapshot, index: int) -> viser.LineSegmentsHandle:
        grasp: GraspCandidate = snapshot.grasps[index]
        segments = self.gripper.glyph_lines(grasp.pose, grasp.width)
        return self.scene.add_line_segments(
            f"/world/grasps/{index}",
            points=np.asarray(segments, np.float32),
            colors=grasp_score_colour(grasp.score, valid=grasp.valid),
            thickness=4.0 if index == snapshot.selected_grasp_index else 1.5,
            thickness_units="screen",
        )

    def draw_grasp(self, snapshot: SessionSnapshot, index: int) -> None:
        """Redraw one glyph (the one being dragged); viser replaces a node added under the same name."""
        if 0 <= index < len(snapshot.grasps) and index < len(self.grasp_handles):
            self.grasp_handles[index] = self._grasp_glyph(snapshot, index)

    def _draw_gizmo(self, snapshot: SessionSnapshot) -> None:
        grasp = snapshot.selected_grasp
        if grasp is None:
            if self._gizmo is not None:
                self._gizmo.remove()
                self._gizmo = None
                self._dragging = False
            return
        wxyz = _wxyz(grasp.pose[:3, :3])
        if self._gizmo is None:
            self._gizmo = self.scene.add_transform_controls(
                "/world/grasps/gizmo", scale=GIZMO_SCALE_M, line_width=2.0, depth_test=False,
                position=grasp.position, wxyz=wxyz,
            )
            self._gizmo.on_update(self._on_gizmo_event)
        elif not self._dragging:  # don't fight the operator's hand while dragging
            self._gizmo.position = grasp.position
            self._gizmo.wxyz = wxyz

    def _on_gizmo_event(self, event: viser.TransformControlsEvent) -> None:
        gizmo = self._gizmo
        if gizmo is None:
            return
        if event.phase == "start":
            self._dragging = True
        elif event.phase == "end":
            self._dragging = False
        self._on_gizmo(event.phase, pose_from_viser(gizmo.position, gizmo.wxyz))
