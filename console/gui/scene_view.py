"""The console's 3D scene: point cloud, detection boxes, grasp glyphs and gizmo, the robot and its
ghost (the planned motion's preview), table, tray, camera.

Drawn from a :class:`console.snapshot.SessionSnapshot`, incrementally: every part keeps the key of
what it last sent (a content digest of its arrays, its ids, its selection) and sends nothing when the
key has not changed, so a Detect on an unchanged scene re-sends the detections and grasps, never the
cloud, the fixtures or the frustum. The operator's clicks and drags go out through the callbacks the
view is given. Colours come from :mod:`core.palette`, the same as the recording's; objects are
coloured by their persistent (track) id, ``snapshot.object_id(detection)``.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Callable, Hashable
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
import trimesh
import viser
from trimesh.visual import ColorVisuals
from viser.extras import ViserUrdf

from console.snapshot import CameraView, Fixture, MotionPreview, SessionSnapshot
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
    FRUSTUM_COLOUR,
    SELECTED_OBJECT_COLOUR,
    TABLE_COLOUR,
    TRAY_COLOUR,
    colour_for_object,
    colours_for_objects,
    grasp_score_colour,
)
from manipulation import PandaGripper
from pipeline.silhouette import draw_silhouette

if TYPE_CHECKING:
    import yourdfpy

IMAGE_PLANE_DEPTH_M = 0.10
"""How far in front of the camera the annotated image is drawn in 3D (clickable)."""
FRUSTUM_THICKNESS_PX = 1.5
"""The frustum's lines, in screen pixels: thin, so it never hides the table."""
MAX_DISPLAY_POINTS = 40_000
"""The 3D view's scene cloud is thinned to at most this many points (a full frame has many more)."""
POINT_SIZE_M = 0.004
"""Square points: without a GPU (software WebGL) round ones cost about twice as much per frame."""
SPARSE_CLOUD_STEP = 12
SPARSE_POINT_SIZE_M = 2.0 * POINT_SIZE_M
"""The cloud drawn during a pick keeps every SPARSE_CLOUD_STEP-th point, drawn larger (see
``SceneView.draw_cloud``): enough to see where the objects stood, at a fraction of a frame's cost
(without a GPU the 3D view redraws continuously while the arm moves, and every point is drawn)."""
GIZMO_SCALE_M = 0.12
"""Length of the grasp gizmo's arrows (metres): about a gripper's size."""
ARM_JOINTS = 7
"""The Panda's arm joints; the cell reports them, then the two fingers."""
ROBOT_MESH_FACES_KEPT = 300
ROBOT_MESH_RATIO = 16
"""Robot meshes with more faces than ROBOT_MESH_FACES_KEPT are drawn with 1/ROBOT_MESH_RATIO of them."""
TABLE_TOP_GAP_M = 0.001
"""The table is drawn a hair below its top: the cloud's table points lie on the top and stay visible."""
GHOST_COLOUR_RGBA = (0.35, 0.70, 1.0, 0.35)
"""The ghost arm (the planned motion's preview): light blue and see-through, so the real arm, the
objects and the cloud show through it and it is never taken for the arm itself."""
GRASP_THICKNESS_PX = 1.5
SELECTED_GRASP_THICKNESS_PX = 4.0
HOME_VIEW_POSITION = (1.20, -0.75, 1.00)
HOME_VIEW_LOOK_AT = (0.36, 0.08, 0.06)
"""The default viewpoint: in front of the table and to the right of the camera, looking at the
middle of the workspace, so the objects, the tray and the arm are all in view and the camera frustum
is off to the side."""

CloudColours = Literal["rgb", "segments"]
"""The cloud in the camera's colours, or each object's segment in its palette colour."""
CLOUD_COLOURS: tuple[CloudColours, ...] = ("rgb", "segments")
DragPhase = Literal["start", "update", "end"]
GizmoCallback = Callable[[DragPhase, npt.NDArray[np.float64]], None]


def pose_from_viser(position: npt.ArrayLike, wxyz: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return pose_matrix(position, quat_xyzw_to_matrix(wxyz_to_xyzw(wxyz)))


def digest(*arrays: npt.ArrayLike) -> bytes:
    """A short content digest of arrays (dtype, shape and bytes): what a drawn part's key compares."""
    h = hashlib.blake2b(digest_size=16)
    for array in arrays:
        a = np.ascontiguousarray(array)
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.digest()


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


def segment_object_ids(snapshot: SessionSnapshot) -> npt.NDArray[np.int64]:
    """Each scene point's object (track) id, -1 for the table and background."""
    segments = np.asarray(snapshot.scene_segments, dtype=np.int64).reshape(-1)
    if not len(segments) or not snapshot.object_ids:
        return segments
    lookup = np.arange(max(int(segments.max()), max(snapshot.object_ids)) + 1, dtype=np.int64)
    for proposal_id, track_id in snapshot.object_ids.items():
        lookup[proposal_id] = track_id
    return np.where(segments >= 0, lookup[np.maximum(segments, 0)], -1)


def cloud_colours(snapshot: SessionSnapshot, mode: CloudColours) -> npt.NDArray[np.uint8]:
    """(N, 3) colours of the scene cloud: the camera's (``rgb``, when the snapshot has them) or the
    segments' palette colours by object id (``segments``)."""
    n = len(snapshot.scene_points)
    if mode == "rgb" and len(snapshot.scene_colors) == n:
        return np.asarray(snapshot.scene_colors, dtype=np.uint8)
    return colours_for_objects(segment_object_ids(snapshot)) if n else np.zeros((0, 3), np.uint8)


LIVE_IMAGE_WIDTH_PX = 320
"""Live frames are sent at most this wide (about the camera panel's width)."""


def camera_key(snapshot: SessionSnapshot) -> tuple[Hashable, ...]:
    """What the annotated camera image depends on: the frame's pixels, the detections drawn on it
    (object id, box, score) and the selection."""
    camera = snapshot.camera
    if camera is None:
        return ("none",)
    if camera.live:
        return ("live", digest(camera.rgb))
    detections = tuple(
        (snapshot.object_id(d), tuple(d.proposal.box_xyxy), round(float(d.score), 3), d.proposal.pixel_count)
        for d in snapshot.detections
    )
    silhouette = None if snapshot.arm_silhouette is None else digest(snapshot.arm_silhouette.mask)
    return ("frame", digest(camera.rgb), detections, snapshot.selected_detection_index, silhouette)


def annotate_camera_image(snapshot: SessionSnapshot) -> npt.NDArray[np.uint8]:
    """The camera image with every detection's mask tinted in its object's colour, its box drawn
    (thick, with a white outline, when selected) and its rank and score written, over the arm's
    silhouette when the operator shows it (``pipeline.silhouette.draw_silhouette``: a calibration
    check). A live frame (taken while the arm moves) is shown as it is, marked LIVE: the masks and the
    silhouette no longer fit it."""
    if snapshot.camera is None:
        return np.zeros((480, 640, 3), np.uint8)
    if snapshot.camera.live:
        # At most LIVE_IMAGE_WIDTH_PX wide: the panel shows it at about that size, and each live
        # frame is then a fraction of the bytes to send and of the pixels for the page to paint. (A
        # sim cell already renders its live frames that small: Session's live_camera_scale.)
        rgb = snapshot.camera.rgb
        if rgb.shape[1] > LIVE_IMAGE_WIDTH_PX:
            size = (LIVE_IMAGE_WIDTH_PX, max(1, round(rgb.shape[0] * LIVE_IMAGE_WIDTH_PX / rgb.shape[1])))
            image = np.asarray(cv2.resize(rgb, size, interpolation=cv2.INTER_AREA), np.uint8)
        else:
            image = np.array(rgb, np.uint8)  # a copy: the label is drawn into it
        text = f"LIVE  t={snapshot.camera.sim_time_s:.1f} s"
        cv2.putText(image, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3)
        cv2.putText(image, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 60, 60), 1)
        return image
    image = snapshot.camera.rgb.copy()
    silhouette = snapshot.arm_silhouette
    if silhouette is not None and silhouette.mask.shape == image.shape[:2]:
        # Under the detections: their labels stay readable where the arm and an object meet.
        image = draw_silhouette(image, silhouette.mask)
    for detection in snapshot.detections:
        colour = colour_for_object(snapshot.object_id(detection))
        mask = detection.proposal.mask
        image[mask] = (0.55 * image[mask] + 0.45 * np.array(colour)).astype(np.uint8)
    for rank, detection in enumerate(snapshot.detections):
        colour = colour_for_object(snapshot.object_id(detection))
        x0, y0, x1, y1 = detection.proposal.box_xyxy
        if rank == snapshot.selected_detection_index:
            cv2.rectangle(image, (x0 - 2, y0 - 2), (x1 + 1, y1 + 1), SELECTED_OBJECT_COLOUR, 1)
            cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), colour, 3)
        else:
            cv2.rectangle(image, (x0, y0), (x1 - 1, y1 - 1), colour, 1)
        label = f"#{rank} {detection.score:.2f}"
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3)
        cv2.putText(image, label, (x0, max(12, y0 - 4)), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1)
    return image


def _main_colour(mesh: trimesh.Trimesh) -> npt.NDArray[np.uint8]:
    """A mesh's one colour (RGBA): its material's, or its colours' main one; light grey if none."""
    visual: Any = mesh.visual
    try:
        colour = visual.to_color().main_color if hasattr(visual, "to_color") else visual.main_color
        return np.asarray(colour, dtype=np.uint8).reshape(-1)[:4]
    except Exception:  # an odd visual: the arm is light grey like the Panda's paint
        return np.array([220, 220, 220, 255], np.uint8)


def lighten_meshes(scene: trimesh.Scene, *, above_faces: int = ROBOT_MESH_FACES_KEPT, ratio: int = ROBOT_MESH_RATIO) -> int:
    """Decimate the scene's big meshes in place (quadric decimation, open3d), each in its material's
    flat colour; returns the faces left. The Panda's visual meshes have about 100k triangles: in a
    browser without a GPU (software WebGL, this machine's headless Chromium) every frame of the 3D
    view draws them, and the arm is most of what a frame costs there (more than the cloud, the
    fixtures and the glyphs together), so fewer triangles is a more responsive page. A few thousand
    still show every link's shape at the console's scale."""
    import open3d as o3d

    faces = 0
    for name, mesh in list(scene.geometry.items()):
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) <= above_faces:
            faces += len(mesh.faces) if isinstance(mesh, trimesh.Trimesh) else 0
            continue
        colour = _main_colour(mesh)
        o3d_mesh = o3d.geometry.TriangleMesh(
            o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=np.float64)),
            o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)),
        ).simplify_quadric_decimation(target_number_of_triangles=max(above_faces // 4, len(mesh.faces) // ratio))
        o3d_mesh.remove_degenerate_triangles()
        lighter = trimesh.Trimesh(np.asarray(o3d_mesh.vertices), np.asarray(o3d_mesh.triangles), process=True)
        lighter.fix_normals()  # decimation can flip faces: wind them all outwards again
        lighter.visual = ColorVisuals(lighter, face_colors=np.tile(colour, (len(lighter.faces), 1)))
        scene.geometry[name] = lighter
        faces += len(lighter.faces)
    return faces


def kinematic_copy(urdf: yourdfpy.URDF) -> yourdfpy.URDF:
    """A second URDF of the same robot and the same (copied) visual meshes, with kinematics of its
    own: posing it leaves ``urdf`` where it is. What the ghost arm is drawn from, without loading
    and decimating the meshes a second time."""
    import yourdfpy

    copy = yourdfpy.URDF(robot=urdf.robot, build_scene_graph=True, load_meshes=False)
    source = urdf.scene
    for node in source.graph.nodes_geometry:
        _, geometry = source.graph[node]
        parent = source.graph.transforms.parents[node]
        local, _ = source.graph.get(frame_to=node, frame_from=parent)
        copy.scene.add_geometry(
            source.geometry[geometry].copy(), geom_name=str(geometry), node_name=node, parent_node_name=parent,
            transform=local,
        )
    return copy


def _wxyz(rotation: npt.ArrayLike) -> npt.NDArray[np.float64]:
    return xyzw_to_wxyz(matrix_to_quat_xyzw(rotation))


def _grasp_key(grasp: GraspCandidate) -> tuple[Hashable, ...]:
    return (digest(grasp.pose), float(grasp.width), bool(grasp.valid), round(float(grasp.score), 4))


class SceneView:
    """The 3D scene of one viser server, redrawn part by part from snapshots.

    on_select_detection(index): a detection's box was clicked. on_pixel(u, v): the camera image
    drawn in 3D was clicked at that image pixel. on_gizmo(phase, pose): the grasp gizmo was grabbed
    ("start"), moved ("update") or let go ("end"), at that 4x4 world pose.

    Each ``draw_*`` returns whether it sent anything.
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
        self.sparse_cloud_handle: viser.PointCloudHandle | None = None
        self.grasp_handles: dict[str, viser.LineSegmentsHandle] = {}
        """The grasp glyph nodes by role: "valid", "refused" (hidden unless shown), "selected"."""
        self._boxes: dict[int, viser.BoxHandle] = {}
        self._outline: viser.BoxHandle | None = None
        self._box_keys: dict[int, Hashable] = {}
        self._index_of_object: dict[int, int] = {}
        self._object_order: list[int] = []
        self._gizmo: viser.TransformControlsHandle | None = None
        self._dragging = False
        self._camera: CameraView | None = None
        self._image_plane: viser.ImageHandle | None = None
        self._robot: ViserUrdf | None = None
        self._ghost: ViserUrdf | None = None
        self._ghost_root: viser.FrameHandle | None = None
        self._ghost_lock = threading.Lock()
        """The ghost is posed by the drawing thread and by a playing preview's thread."""
        self._fixture_handles: dict[str, viser.BoxHandle] = {}
        self._keys: dict[str, Hashable] = {}

        self.scene.set_up_direction("+z")
        # Without a GPU (software WebGL, as in this machine's headless Chromium) every frame is drawn
        # by the CPU: no shadow pass and no image-based lighting (the environment map's per-pixel
        # lookups), which cut the cost of a frame about in half here; the default lights remain.
        self.scene.configure_default_lights(cast_shadow=False)
        self.scene.configure_environment_map(hdri=None)
        server.initial_camera.position = HOME_VIEW_POSITION
        server.initial_camera.look_at = HOME_VIEW_LOOK_AT
        server.initial_camera.up = (0.0, 0.0, 1.0)

    def _changed(self, part: str, key: Hashable) -> bool:
        """True (and the key kept) when ``part`` must be redrawn for ``key``."""
        if self._keys.get(part) == key:
            return False
        self._keys[part] = key
        return True

    def forget(self) -> None:
        """Forget what was drawn, so the next draws send everything again."""
        self._keys.clear()
        self._box_keys.clear()

    # ---------------------------------------------------------------- viewpoints
    def home_view(self, client: viser.ClientHandle) -> None:
        """Put one browser's viewpoint back to the default (table, objects, tray and arm in view)."""
        client.camera.up_direction = (0.0, 0.0, 1.0)
        client.camera.position = HOME_VIEW_POSITION
        client.camera.look_at = HOME_VIEW_LOOK_AT

    def camera_view(self, client: viser.ClientHandle) -> bool:
        """Look through the work cell's camera from one browser (the image drawn in 3D fills the
        view, and a click on an object selects it). False when there is no camera yet."""
        camera = self._camera
        if camera is None:
            return False
        pose = np.asarray(camera.cam_to_world, dtype=np.float64)
        forward, down = pose[:3, 2], pose[:3, 1]
        k = camera.intrinsics
        # A vertical field of view wide enough that the whole image fits the browser's 3D canvas
        # (usually narrower than the camera's 4:3).
        aspect = client.camera.image_width / max(1, client.camera.image_height)
        vertical = 2 * np.arctan2(k.height / 2, k.fy)
        fits_width = 2 * np.arctan(np.tan(np.arctan2(k.width / 2, k.fx)) / max(aspect, 1e-3))
        client.camera.fov = float(min(max(vertical, fits_width) * 1.04, np.radians(150)))
        client.camera.up_direction = tuple(-down)
        client.camera.position = tuple(pose[:3, 3] - 0.02 * forward)
        client.camera.look_at = tuple(pose[:3, 3] + 0.6 * forward)
        return True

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
            lighten_meshes(urdf.scene)
            self._robot = ViserUrdf(self.server, urdf, root_node_name="/world/robot")
        except Exception as exc:  # the console works without the robot drawing
            return f"robot model not drawn: {exc}"
        try:
            # The ghost is a second arm of the same (lightened) meshes, with kinematics of its own:
            # posing it never moves the arm, from whichever thread it is posed.
            self._ghost_root = self.scene.add_frame("/world/ghost", show_axes=False, visible=False)
            self._ghost = ViserUrdf(
                self.server, kinematic_copy(urdf), root_node_name="/world/ghost", mesh_color_override=GHOST_COLOUR_RGBA
            )
        except Exception as exc:  # the console works without the preview's ghost
            return f"motion preview ghost not drawn: {exc}"
        return None

    @property
    def ghost_handle(self) -> viser.FrameHandle | None:
        """The ghost arm's root node (None when the arm could not be drawn)."""
        return self._ghost_root

    def draw_robot(self, positions: npt.NDArray[np.float64]) -> bool:
        if self._robot is None or len(positions) <= ARM_JOINTS:
            return False
        cfg = np.asarray(positions[: ARM_JOINTS + 1], dtype=np.float64)
        if not self._changed("robot", digest(np.round(cfg, 5))):
            return False
        # ViserUrdf actuates the arm joints + finger 1 (finger 2 mimics it); the cell reports both fingers.
        # One window for all links: the page applies a pose whole, in one 3D frame, instead of part
        # of the arm in one frame and the rest in the next (each a full redraw without a GPU).
        with self.server.atomic():
            self._robot.update_cfg(cfg)
        return True

    # ---------------------------------------------------------------- ghost (motion preview)
    def draw_ghost(self, preview: MotionPreview | None, time_s: float, *, visible: bool = True) -> bool:
        """The preview's ghost arm at ``time_s`` into the planned motion; hidden when there is no
        preview with samples (or ``visible`` is False: while the real arm runs)."""
        show = visible and preview is not None and preview.has_samples
        sent = False
        if self._ghost_root is not None and self._changed("ghost_visible", show):
            self._ghost_root.visible = show
            sent = True
        if show and preview is not None:
            sent = self.pose_ghost(preview, time_s) or sent
        return sent

    def pose_ghost(self, preview: MotionPreview, time_s: float) -> bool:
        """Pose the ghost at ``time_s`` into ``preview`` (any thread): the planned joints, the fingers
        open, or closed to the grasp's width while they hold the object."""
        if self._ghost is None or not preview.has_samples:
            return False
        arm = np.asarray(preview.positions_at(time_s), dtype=np.float64)[:ARM_JOINTS]
        finger = preview.grasp_width / 2.0 if preview.closed_at(time_s) else self.gripper.max_width / 2.0
        cfg = np.append(arm, finger)
        with self._ghost_lock:
            if not self._changed("ghost_pose", digest(np.round(cfg, 5))):
                return False
            with self.server.atomic():  # one pose, one 3D frame (as the arm's)
                self._ghost.update_cfg(cfg)
        return True

    # ---------------------------------------------------------------- fixtures
    def draw_fixtures(self, snapshot: SessionSnapshot) -> bool:
        """The cell's fixtures (table, tray floor and walls) as solid boxes in the colours the camera
        sees them in; a named region that no fixture draws as a thin wireframe. A cell that knows no
        fixtures gets none: the view draws the cell it is given, never a guess of it."""
        fixture_kinds = {f.kind for f in snapshot.fixtures}
        regions = {n: b for n, b in snapshot.regions.items() if n not in fixture_kinds}
        key = (
            round(snapshot.table_height, 4),
            tuple((f.name, f.kind, f.lo, f.hi) for f in snapshot.fixtures),
            tuple(sorted((n, tuple(map(tuple, b))) for n, b in regions.items())),
        )
        if not self._changed("fixtures", key):
            return False
        for handle in self._fixture_handles.values():
            handle.remove()
        self._fixture_handles = {}
        for fixture in snapshot.fixtures:
            self._fixture_handles[fixture.name] = self._draw_fixture(fixture)
        for name, (lo, hi) in regions.items():
            lo_a, hi_a = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
            if np.isfinite(snapshot.table_height):
                lo_a[2] = max(lo_a[2], snapshot.table_height)
            self._fixture_handles[f"region/{name}"] = self.scene.add_box(
                f"/world/fixtures/regions/{name}", color=TRAY_COLOUR, dimensions=hi_a - lo_a, wireframe=True,
                position=(lo_a + hi_a) / 2.0, cast_shadow=False,
            )
        return True

    def _draw_fixture(self, fixture: Fixture) -> viser.BoxHandle:
        lo, hi = np.asarray(fixture.lo, dtype=np.float64), np.asarray(fixture.hi, dtype=np.float64)
        if fixture.kind == "table":
            hi[2] -= TABLE_TOP_GAP_M
        return self.scene.add_box(
            f"/world/fixtures/{fixture.name}",
            color=TABLE_COLOUR if fixture.kind == "table" else TRAY_COLOUR,
            dimensions=np.maximum(hi - lo, 1e-4),
            position=(lo + hi) / 2.0,
            cast_shadow=False,
        )

    # ---------------------------------------------------------------- camera
    def draw_camera(self, snapshot: SessionSnapshot, annotated: npt.NDArray[np.uint8]) -> bool:
        """The frustum (thin, small; only when the camera moved) and the annotated image on its image
        plane (a click on it selects the object under the click)."""
        camera = snapshot.camera
        self._camera = camera
        if camera is None:
            return False
        k = camera.intrinsics
        pose_key = (digest(camera.cam_to_world), k.width, k.height, round(k.fx, 3), round(k.fy, 3))
        if self._changed("frustum", pose_key):
            fov = 2 * np.arctan2(k.height / 2, k.fy)
            self.scene.add_camera_frustum(
                "/world/camera",
                fov=float(fov),
                aspect=k.width / k.height,
                scale=IMAGE_PLANE_DEPTH_M,
                thickness=FRUSTUM_THICKNESS_PX,
                thickness_units="screen",
                color=FRUSTUM_COLOUR,
                wxyz=_wxyz(camera.cam_to_world[:3, :3]),
                position=camera.cam_to_world[:3, 3],
                cast_shadow=False,
            )
            self._image_plane = None  # the frustum's children went with it
        small = np.ascontiguousarray(annotated[::2, ::2])
        if self._image_plane is None:
            self._image_plane = self.scene.add_image(
                "/world/camera/image",
                small,
                render_width=IMAGE_PLANE_DEPTH_M * k.width / k.fx,
                render_height=IMAGE_PLANE_DEPTH_M * k.height / k.fy,
                format="jpeg",
                position=(0.0, 0.0, IMAGE_PLANE_DEPTH_M),
                cast_shadow=False,
            )
            self._image_plane.on_click(self._on_image_click)
        else:
            self._image_plane.image = small
        return True

    def _on_image_click(self, event: viser.SceneNodePointerEvent) -> None:
        camera = self._camera
        if camera is None:
            return
        k = camera.intrinsics
        pixel = pixel_from_click(camera.cam_to_world, k.fx, k.fy, k.cx, k.cy, event.ray_origin, event.ray_direction)
        if pixel is not None:
            self._on_pixel(*pixel)

    # ---------------------------------------------------------------- cloud
    def draw_cloud(self, snapshot: SessionSnapshot, mode: CloudColours, *, sparse: bool = False) -> bool:
        """The scene cloud (thinned), in camera or segment colours. Sends the points only when they
        changed; a colour toggle sends the colours alone. sparse: show the lighter copy (every
        SPARSE_CLOUD_STEP-th point) instead, as during a pick, when the frame the cloud comes from is
        stale anyway and the 3D view redraws continuously (the cloud is most of a frame's cost
        without a GPU); switching is a visibility change, nothing is re-sent."""
        points = np.asarray(snapshot.scene_points)
        colours = cloud_colours(snapshot, mode)
        if len(points) > MAX_DISPLAY_POINTS:  # every k-th point: enough to see, light to send and draw
            step = -(-len(points) // MAX_DISPLAY_POINTS)
            points, colours = points[::step], colours[::step]
        points32 = points.astype(np.float32)
        points_key, colours_key = digest(points32), digest(colours)
        sent = False
        if self.cloud_handle is not None and self._keys.get("cloud_points") == points_key:
            if self._changed("cloud_colours", colours_key):
                self.cloud_handle.colors = colours
                if self.sparse_cloud_handle is not None:
                    self.sparse_cloud_handle.colors = np.ascontiguousarray(colours[::SPARSE_CLOUD_STEP])
                sent = True
        else:
            self._keys["cloud_points"], self._keys["cloud_colours"] = points_key, colours_key
            self._keys["cloud_sparse"] = sparse
            self.cloud_handle = self.scene.add_point_cloud(
                "/world/scene/cloud", points32, colours, point_size=POINT_SIZE_M, point_shape="square",
                visible=not sparse,
            )
            self.sparse_cloud_handle = self.scene.add_point_cloud(
                "/world/scene/cloud_sparse", np.ascontiguousarray(points32[::SPARSE_CLOUD_STEP]),
                np.ascontiguousarray(colours[::SPARSE_CLOUD_STEP]), point_size=SPARSE_POINT_SIZE_M,
                point_shape="square", visible=sparse,
            )
            return True
        if self._changed("cloud_sparse", sparse):
            self.cloud_handle.visible = not sparse
            if self.sparse_cloud_handle is not None:
                self.sparse_cloud_handle.visible = sparse
            sent = True
        return sent

    # ---------------------------------------------------------------- objects
    @property
    def object_handles(self) -> list[viser.BoxHandle]:
        """The detections' 3D boxes, in detection order."""
        return [self._boxes[oid] for oid in self._object_order if oid in self._boxes]

    @property
    def gizmo_handle(self) -> viser.TransformControlsHandle | None:
        """The selected grasp's gizmo (None when no grasp is selected)."""
        return self._gizmo

    def draw_objects(self, snapshot: SessionSnapshot) -> bool:
        """Each detection's oriented 3D box in its object's colour (wireframe; the selected one
        solid and translucent, with a white outline). Only boxes whose object, pose or selection
        changed are sent."""
        order = [snapshot.object_id(d) for d in snapshot.detections]
        selected = snapshot.selected_detection_index
        self._index_of_object = {oid: i for i, oid in enumerate(order)}
        self._object_order = order
        sent = False
        for oid in [o for o in self._boxes if o not in self._index_of_object]:
            self._boxes.pop(oid).remove()
            self._box_keys.pop(oid, None)
            sent = True
        for index, detection in enumerate(snapshot.detections):
            oid = order[index]
            p = detection.proposal
            is_selected = index == selected
            key = (digest(p.center, p.extents, p.rotation), is_selected)
            if self._box_keys.get(oid) == key and oid in self._boxes:
                continue
            self._box_keys[oid] = key
            extents = np.asarray(p.extents, dtype=np.float64) + (0.01 if is_selected else 0.0)
            handle = self.scene.add_box(
                f"/world/objects/{oid}/box",
                color=colour_for_object(oid),
                dimensions=extents,
                wireframe=not is_selected,
                opacity=0.45 if is_selected else None,
                wxyz=_wxyz(p.rotation),
                position=p.center,
                cast_shadow=False,
            )
            handle.on_click(lambda _, o=oid: self._click_object(o))
            self._boxes[oid] = handle
            sent = True
        outline_key = None
        if selected is not None and 0 <= selected < len(snapshot.detections):
            p = snapshot.detections[selected].proposal
            outline_key = digest(p.center, p.extents, p.rotation)
        if self._changed("outline", outline_key):
            sent = True
            if self._outline is not None:
                self._outline.remove()
                self._outline = None
            if outline_key is not None and selected is not None:
                p = snapshot.detections[selected].proposal
                self._outline = self.scene.add_box(
                    "/world/objects/selected_outline", color=SELECTED_OBJECT_COLOUR,
                    dimensions=np.asarray(p.extents, dtype=np.float64) + 0.016, wireframe=True,
                    wxyz=_wxyz(p.rotation), position=p.center, cast_shadow=False,
                )
        return sent

    def _click_object(self, object_id: int) -> None:
        index = self._index_of_object.get(object_id)
        if index is not None:
            self._on_select_detection(index)

    # ---------------------------------------------------------------- grasps
    def _glyphs(self, grasps: list[GraspCandidate]) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
        segments = [np.asarray(self.gripper.glyph_lines(g.pose, g.width), np.float32) for g in grasps]
        colours = [
            np.broadcast_to(np.array(grasp_score_colour(g.score, valid=g.valid), np.uint8), (len(s), 2, 3))
            for g, s in zip(grasps, segments, strict=True)
        ]
        return np.concatenate(segments), np.ascontiguousarray(np.concatenate(colours))

    def _set_glyphs(self, role: str, grasps: list[GraspCandidate], thickness: float, visible: bool = True) -> None:
        old = self.grasp_handles.pop(role, None)
        if not grasps:
            if old is not None:
                old.remove()
            return
        points, colours = self._glyphs(grasps)
        self.grasp_handles[role] = self.scene.add_line_segments(
            f"/world/grasps/{role}", points=points, colors=colours, thickness=thickness,
            thickness_units="screen", visible=visible,
        )

    def draw_grasps(self, snapshot: SessionSnapshot, show_refused: bool) -> bool:
        """The candidates as gripper glyphs: the valid ones (amber to green by score) always, the
        refused ones (red) only when asked for, the selected one thick. A new selection re-sends the
        selected glyph and the (light) batches it left, a toggle of the refused ones only their
        visibility."""
        grasps = list(snapshot.grasps)
        selected = snapshot.selected_grasp_index
        content = (tuple(_grasp_key(g) for g in grasps), selected)
        sent = False
        if self._changed("grasps", content):
            others = [g for i, g in enumerate(grasps) if i != selected]
            self._set_glyphs("valid", [g for g in others if g.valid], GRASP_THICKNESS_PX)
            self._set_glyphs("refused", [g for g in others if not g.valid], GRASP_THICKNESS_PX, visible=show_refused)
            self._keys["refused_visible"] = show_refused
            self._set_selected_glyph(snapshot)
            sent = True
        refused = self.grasp_handles.get("refused")
        if refused is not None and self._changed("refused_visible", show_refused):
            refused.visible = show_refused
            sent = True
        return sent

    def _set_selected_glyph(self, snapshot: SessionSnapshot) -> None:
        grasp = snapshot.selected_grasp
        self._set_glyphs("selected", [grasp] if grasp is not None else [], SELECTED_GRASP_THICKNESS_PX)
        self._keys["selected_glyph"] = None if grasp is None else _grasp_key(grasp)

    def draw_grasp(self, snapshot: SessionSnapshot, index: int) -> bool:
        """Redraw the selected glyph alone (while it is dragged)."""
        if index != snapshot.selected_grasp_index or snapshot.selected_grasp is None:
            return False
        if not self._changed("selected_glyph", _grasp_key(snapshot.selected_grasp)):
            return False
        self._set_selected_glyph(snapshot)
        return True

    def draw_gizmo(self, snapshot: SessionSnapshot) -> bool:
        """The selected grasp's gizmo, hidden while a pick runs: the grasp cannot be adjusted then, and
        its many handles would be redrawn with every pose of the arm."""
        grasp = snapshot.selected_grasp
        if grasp is None:
            if self._gizmo is not None:
                self._gizmo.remove()
                self._gizmo = None
                self._dragging = False
                self._keys.pop("gizmo", None)
                self._keys.pop("gizmo_visible", None)
                return True
            return False
        wxyz = _wxyz(grasp.pose[:3, :3])
        visible = snapshot.busy != "execute"
        if self._gizmo is None:
            self._gizmo = self.scene.add_transform_controls(
                "/world/grasps/gizmo", scale=GIZMO_SCALE_M, line_width=2.0, depth_test=False,
                position=grasp.position, wxyz=wxyz, visible=visible,
            )
            self._gizmo.on_update(self._on_gizmo_event)
            self._keys["gizmo"] = digest(grasp.pose)
            self._keys["gizmo_visible"] = visible
            return True
        sent = False
        if self._changed("gizmo_visible", visible):
            self._gizmo.visible = visible
            sent = True
        if self._dragging or not self._changed("gizmo", digest(grasp.pose)):
            return sent  # don't fight the operator's hand while dragging
        self._gizmo.position = grasp.position
        self._gizmo.wxyz = wxyz
        return True

    def _on_gizmo_event(self, event: viser.TransformControlsEvent) -> None:
        gizmo = self._gizmo
        if gizmo is None:
            return
        if event.phase == "start":
            self._dragging = True
        elif event.phase == "end":
            self._dragging = False
        self._on_gizmo(event.phase, pose_from_viser(gizmo.position, gizmo.wxyz))
